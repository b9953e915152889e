"""Build the rotpen FMUs (FMI 2.0 and FMI 3.0, Model Exchange + Co-Simulation).

The units, their variable tables and modelDescription.xml files all come from the Rust
crate ``rotpen_fmu`` (``fmu/`` in the source tree); this module only finds them and zips.
They come from one of two places:

* **the bundle** an installed wheel carries (``rotpen/_fmu/``: the shared library exporting
  every ``fmi2*`` and ``fmi3*`` function, and every unit's generated model descriptions,
  written by ``build.rs`` when the wheel was built): packing takes seconds, no cargo, no
  source tree;
* **the source tree**, for developers and other platforms: ``cargo build --release -p
  rotpen_fmu`` builds the library and the ``rotpen-fmu-xml`` tool (``--list`` names the
  units, ``UNIT 2|3`` prints the XML). This needs cargo and a clone.

By default a package that sits in a source tree (``python/rotpen`` beside ``fmu/``) builds
from source, so a developer's FMUs follow their edits; an installed package uses its bundle,
and without one builds from the tree named by ``$ROTPEN_SOURCE`` or the working directory.
Each ``.fmu`` gets ``modelDescription.xml`` and the library as
``binaries/linux64/<unit>.so`` (FMI 2) or ``binaries/x86_64-linux/<unit>.so`` (FMI 3).

With ``params`` (``--params FILE``: the ``params.toml`` that ``rotpen identify`` writes, or a
preset name) the physical parameters start at those values: the model description states them
and ``resources/start_values.txt`` carries them to the library, which starts every instance of
that ``.fmu`` there (an importer that sets nothing simulates the fitted rig).

Command line::

    python -m rotpen.fmu build --out DIR [--unit NAME ...] [--version 2|3 ...] [--params FILE] [--from-source]
                               [--debug]
    python -m rotpen.fmu list
    python -m rotpen.fmu xml UNIT VERSION
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .record import write_atomic

__all__ = ["Artifacts", "Bundle", "build", "build_library", "bundled", "list_units", "main", "model_description",
           "resolve", "source_root", "with_start_values"]

VERSIONS = ("2", "3")
#: The file in an FMU's resources/ the library takes start values from (``START_FILE`` in
#: fmu/src/spec.rs): ``name = value`` per line.
START_FILE = "start_values.txt"
_PLATFORM = {"2": "linux64", "3": "x86_64-linux"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: the same sources give the same .fmu bytes


@dataclass(frozen=True)
class Artifacts:
    """What ``cargo build -p rotpen_fmu`` produced."""

    library: Path
    xml_tool: Path


@dataclass(frozen=True)
class Bundle:
    """The FMU library and model descriptions an installed wheel carries (``rotpen/_fmu/``)."""

    folder: Path

    @property
    def library(self) -> Path:
        """The shared library of every unit."""
        return self.folder / (self.folder / "library.txt").read_text().strip()

    def units(self) -> list[str]:
        """The units' names, as the Rust registry lists them."""
        return (self.folder / "units.txt").read_text().split()

    def description(self, unit: str, version: str) -> str:
        """The generated modelDescription.xml of ``unit`` for FMI ``version``."""
        if unit not in self.units():
            raise ValueError(f"unknown unit {unit!r}; known: {self.units()}")
        return (self.folder / f"fmi{version}" / f"{unit}.xml").read_text()


BUNDLE_DIR = Path(__file__).with_name("_fmu")


def bundled() -> Bundle | None:
    """The bundle of this installation, or None (a source tree, or a wheel built without it)."""
    b = Bundle(BUNDLE_DIR)
    try:
        return b if b.library.is_file() and b.units() else None
    except OSError:
        return None


def _in_source_tree() -> bool:
    root = Path(__file__).resolve().parents[2]
    return (root / "fmu" / "Cargo.toml").is_file() and (root / "rust_core").is_dir()


def resolve(from_source: bool | None = None, release: bool = True, quiet: bool = True) -> Artifacts | Bundle:
    """Where the FMUs come from: the bundle, or a cargo build of the source tree
    (``from_source=True``; None: source in a source tree, else the bundle if there is one)."""
    if from_source is None:
        from_source = _in_source_tree() or bundled() is None
    if not from_source:
        b = bundled()
        if b is None:
            raise RuntimeError("this rotpen installation carries no FMU bundle (rotpen/_fmu/): install the wheel, "
                               "or build from a source tree with cargo (--from-source)")
        return b
    if not quiet:
        print("building the FMU library with cargo (a cold build takes a few minutes; cargo's progress follows)",
              file=sys.stderr, flush=True)
    return build_library(release=release, quiet=quiet)


def source_root() -> Path:
    """The repository root: the FMUs are built from source with cargo. Looked for in
    ``$ROTPEN_SOURCE``, beside the package (an editable install), then in the working
    directory and its parents (a clone with rotpen installed from it)."""
    candidates = []
    if os.environ.get("ROTPEN_SOURCE"):
        candidates.append(Path(os.environ["ROTPEN_SOURCE"]))
    candidates.append(Path(__file__).resolve().parents[2])
    cwd = Path.cwd().resolve()
    candidates += [cwd, *cwd.parents]
    for root in candidates:
        if (root / "fmu" / "Cargo.toml").is_file() and (root / "rust_core").is_dir():
            return root
    raise RuntimeError(
        "this rotpen installation carries no FMU bundle, and the rotpen source tree (with "
        "fmu/Cargo.toml) was not found beside the package, in the working directory or its "
        "parents, or in $ROTPEN_SOURCE: install the wheel (which packs the FMUs without cargo), "
        "or build them from a clone of the repository with cargo"
    )


def build_library(release: bool = True, quiet: bool = True) -> Artifacts:
    """Runs cargo in the source tree (default target dir, or ``$CARGO_TARGET_DIR``) and returns
    the artifacts; a clear error when there is no tree or no cargo."""
    import shutil

    root = source_root()
    if shutil.which("cargo") is None:
        raise RuntimeError(f"building the FMUs from the source tree {root} needs cargo (Rust), which is not on "
                           "PATH: install Rust, or install the wheel, which packs the FMUs without it")
    cmd = ["cargo", "build", "-p", "rotpen_fmu", "--message-format=json-render-diagnostics"]
    if release:
        cmd.insert(2, "--release")
    proc = subprocess.run(
        cmd,
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE if quiet else None,
        text=True,
    )
    if proc.returncode != 0:
        detail = proc.stderr[-4000:] if quiet and proc.stderr else ""
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode})\n{detail}")
    library = tool = None
    for line in proc.stdout.splitlines():
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if msg.get("reason") != "compiler-artifact":
            continue
        target = msg.get("target", {})
        if target.get("name") == "rotpen_fmu" and "cdylib" in target.get("kind", []):
            library = next((Path(f) for f in msg.get("filenames", []) if f.endswith(".so")), library)
        elif target.get("name") == "rotpen-fmu-xml" and msg.get("executable"):
            tool = Path(msg["executable"])
    if library is None or tool is None:
        raise RuntimeError("cargo did not report the rotpen_fmu library and the rotpen-fmu-xml tool")
    return Artifacts(library, tool)


def _tool(artifacts: Artifacts, *args: str) -> str:
    proc = subprocess.run(
        [str(artifacts.xml_tool), *args], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise RuntimeError(f"rotpen-fmu-xml {' '.join(args)}: {proc.stderr.strip()}")
    return proc.stdout


def list_units(artifacts: Artifacts | Bundle | None = None) -> list[str]:
    """Names (modelIdentifiers) of all units, from the Rust registry."""
    artifacts = artifacts or resolve()
    if isinstance(artifacts, Bundle):
        return artifacts.units()
    return _tool(artifacts, "--list").split()


def model_description(unit: str, version: str | int, artifacts: Artifacts | Bundle | None = None) -> str:
    """The generated modelDescription.xml of ``unit`` for FMI ``version`` (2 or 3)."""
    artifacts = artifacts or resolve()
    if isinstance(artifacts, Bundle):
        return artifacts.description(unit, _version(version))
    return _tool(artifacts, unit, _version(version))


def _version(v: str | int) -> str:
    s = str(v).split(".")[0]
    if s not in VERSIONS:
        raise ValueError(f"FMI version must be 2 or 3, got {v!r}")
    return s


def _zip_entry(zf: zipfile.ZipFile, name: str, data: bytes, mode: int = 0o644) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = mode << 16
    zf.writestr(info, data)


def with_start_values(xml: str, params: Any) -> tuple[str, str | None]:
    """A unit's model description with its physical parameters' start values set to
    ``params`` (a `rotpen.Params`), and the text of ``resources/start_values.txt`` that makes
    the library start there; the description unchanged and None for a unit without them."""
    import re

    from .params import PARAM_NAMES

    if not re.search(rf'\bname="{PARAM_NAMES[0]}"', xml):
        return xml, None
    lines = ["# rotpen fmu build --params: the physical parameters' start values"]
    for name in PARAM_NAMES:
        value = repr(float(params[name]))
        n = re.escape(name)
        # FMI 3: start on the variable's element; FMI 2: on its <Real> child.
        pattern = (rf'(<Float64\s[^>]*?\bname="{n}"[^>]*?\bstart=")[^"]*(")|'
                   rf'(<ScalarVariable\s[^>]*?\bname="{n}"[^>]*>\s*<Real\b[^>]*?\bstart=")[^"]*(")')
        xml, count = re.subn(pattern, lambda m, v=value: f"{m.group(1) or m.group(3)}{v}{m.group(2) or m.group(4)}",
                             xml)
        if count != 1:
            raise RuntimeError(f"the model description has {count} start values of {name}, not one")
        lines.append(f"{name} = {value}")
    return xml, "\n".join(lines) + "\n"


def build(
    out_dir: str | os.PathLike[str],
    units: Iterable[str] | None = None,
    versions: Sequence[str | int] = VERSIONS,
    release: bool = True,
    quiet: bool = False,
    from_source: bool | None = None,
    params: Any = None,
) -> dict[tuple[str, str], Path]:
    """Builds every unit (or ``units``) for every FMI version into ``out_dir``.

    Layout: ``out_dir/fmi2/<unit>.fmu`` and ``out_dir/fmi3/<unit>.fmu``. Returns
    ``{(unit, "2" | "3"): path}`` and prints where the files are unless ``quiet``. The library
    and descriptions come from the installed bundle or a cargo build (``from_source``, see
    `resolve`); ``release`` applies to a cargo build only. ``params`` (a `rotpen.Params`, e.g.
    a fitted set): the physical parameters' start values (default: the paper's set).
    """
    from .params import Params

    if params is not None and not isinstance(params, Params):
        raise ValueError(f"params must be a rotpen.Params, got {type(params).__name__}")
    artifacts = resolve(from_source, release=release, quiet=quiet)
    known = list_units(artifacts)
    chosen = list(units) if units is not None else known
    unknown = sorted(set(chosen) - set(known))
    if unknown:
        raise ValueError(f"unknown unit(s) {unknown}; known: {known}")
    library = artifacts.library.read_bytes()
    out = Path(out_dir)
    result: dict[tuple[str, str], Path] = {}
    for v in (_version(v) for v in versions):
        folder = out / f"fmi{v}"
        folder.mkdir(parents=True, exist_ok=True)
        for unit in chosen:
            xml = model_description(unit, v, artifacts)
            starts = None
            if params is not None:
                xml, starts = with_start_values(xml, params)
            path = folder / f"{unit}.fmu"

            def pack(f, xml=xml, unit=unit, v=v, starts=starts) -> None:
                with zipfile.ZipFile(f, "w") as zf:
                    _zip_entry(zf, "modelDescription.xml", xml.encode())
                    _zip_entry(zf, f"binaries/{_PLATFORM[v]}/{unit}.so", library, 0o755)
                    if starts is not None:
                        _zip_entry(zf, f"resources/{START_FILE}", starts.encode())

            write_atomic(path, pack, mode="wb")  # an interrupted build leaves no half-written .fmu
            result[(unit, v)] = path
            if not quiet:
                print(f"FMI {v}.0  {unit:<24} {path}")
    return result


def variable_table(unit: str, artifacts: Artifacts | Bundle | None = None) -> str:
    """A Markdown table of a unit's variables (from its FMI 3 modelDescription.xml): value
    reference, name, causality, type, unit, start, description."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(model_description(unit, "3", artifacts))
    lines = ["| vr | name | causality | type | unit | start | description |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for v in root.find("ModelVariables"):
        start = v.get("start", "")
        desc = v.get("description", "").replace("|", "/")
        lines.append(f"| {v.get('valueReference')} | `{v.get('name')}` | {v.get('causality', 'local')} | "
                     f"{v.tag} | {v.get('unit', '')} | {start} | {desc} |")
    return "\n".join(lines)


def tables(artifacts: Artifacts | Bundle | None = None) -> str:
    """The variable tables of every unit, as in docs/reference/fmu-variables.md."""
    artifacts = artifacts or resolve()
    return "\n\n".join(f"#### {u}\n\n{variable_table(u, artifacts)}" for u in list_units(artifacts)) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """The `rotpen fmu` command (build, list, table, xml); returns the exit code."""
    parser = argparse.ArgumentParser(prog="rotpen fmu", description="Build the rotpen FMUs (FMI 2.0 and 3.0) and "
                                     "the SSP files of the paper's diagrams.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build the .fmu files")
    b.add_argument("--out", required=True, help="output directory (fmi2/ and fmi3/ are created in it)")
    b.add_argument("--unit", action="append", help="only this unit (repeatable); default: all")
    b.add_argument("--version", action="append", choices=VERSIONS, help="only this FMI version (repeatable)")
    b.add_argument("--from-source", action="store_true",
                   help="build the library with cargo in the source tree even where the installed package "
                        "carries one (the default in a source tree)")
    b.add_argument("--debug", action="store_true", help="debug build of the library (with --from-source)")
    b.add_argument("--params", metavar="FILE",
                   help="start the physical parameters at these values: a parameter file (the params.toml "
                        "rotpen identify writes) or a preset name; default: the paper's set (without it "
                        "the build also writes the SSP files of the paper's diagrams)")
    sub.add_parser("list", help="list the units")
    sub.add_parser("table", help="print every unit's variable table (Markdown, as in the docs' FMU reference)")
    x = sub.add_parser("xml", help="print a generated modelDescription.xml")
    x.add_argument("unit", help="unit name (rotpen fmu list)")
    x.add_argument("version", choices=VERSIONS, help="FMI version")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "build":
            params = None
            if args.params is not None:
                from .params import PRESET_NAMES, Params

                params = Params.preset(args.params) if args.params in PRESET_NAMES else Params.from_file(args.params)
            Path(args.out).mkdir(parents=True, exist_ok=True)  # a folder that cannot be made fails before cargo
            build(args.out, args.unit, args.version or VERSIONS, release=not args.debug,
                  from_source=True if args.from_source or args.debug else None, params=params)
            if not args.unit and params is None:
                # (The SSP systems are the shipped scenarios' diagrams: they bind those
                # scenarios' own parameters, so they come with the default build only.)
                from .cosim import write_ssps

                for path in write_ssps(args.out):
                    name = f"{path.parent.name}/{path.stem}" if path.parent.name == "closed-loop" else path.stem
                    print(f"SSP      {name:<24} {path}")
        elif args.cmd == "table":
            sys.stdout.write(tables())
        elif args.cmd == "list":
            print("\n".join(list_units()))
        else:
            sys.stdout.write(model_description(args.unit, args.version))
    except (RuntimeError, ValueError) as e:
        print(f"rotpen fmu: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        where = f" {e.filename}" if getattr(e, "filename", None) else ""
        print(f"rotpen fmu: error: cannot write{where}: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
