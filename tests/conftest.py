import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
# The FMU builder finds the sources here even when rotpen is installed non-editable.
os.environ.setdefault("ROTPEN_SOURCE", str(ROOT))


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """Every unit as an FMI 2 and an FMI 3 FMU, built (or packed from the wheel's bundle) once per
    session: ``(folder, {(unit, version): path})``, the FMUs in ``folder/fmi2`` and ``folder/fmi3``.
    Tests read them and write their own files elsewhere (SSPs go to ``folder/ssp``)."""
    import rotpen.fmu

    out = tmp_path_factory.mktemp("fmus")
    return out, rotpen.fmu.build(out, quiet=True)


@pytest.fixture(scope="session")
def fmu_dir(built_fmus):
    """The folder of the session's FMUs (`built_fmus`)."""
    return built_fmus[0]


@pytest.fixture(scope="session")
def fmus(built_fmus):
    """The session's FMUs by (unit, version) (`built_fmus`)."""
    return built_fmus[1]


@pytest.fixture(scope="session")
def unzipped(fmus, tmp_path_factory):
    """Each of the session's FMUs extracted once, by (unit, version)."""
    from fmpy import extract

    base = tmp_path_factory.mktemp("unzipped")
    return {key: extract(str(path), unzipdir=str(base / f"{key[0]}_{key[1]}")) for key, path in fmus.items()}


@pytest.fixture(autouse=True)
def _keep_working_directory():
    # fmpy changes into a library's folder while loading it and stays there if loading fails.
    cwd = os.getcwd()
    yield
    os.chdir(cwd)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long runs, opt-in (e.g. RUN_RL_REFERENCE=1 for the RL reference results)")
