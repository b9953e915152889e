"""The README's generated parts agree with their source of truth, and its Python runs."""

import re
import subprocess
import sys
from pathlib import Path

from rotpen.params import markdown_table

README = (Path(__file__).parents[1] / "README.md").read_text()


def test_readme_parameter_table_is_the_generated_one():
    assert markdown_table() in README


def test_readme_names_existing_scenarios():
    import rotpen

    for name in rotpen.scenario.available():
        assert f"`{name}`" in README, name


def test_native_stub_covers_every_native_name():
    import re

    import rotpen._core as core

    stub = (Path(__file__).parents[1] / "python" / "rotpen" / "_core.pyi").read_text()
    for name in (n for n in dir(core) if not n.startswith("_")):
        assert re.search(rf"\b(def|class) {name}\b|^{name}\s*:", stub, re.M), name


def test_the_scenario_field_reference_is_the_generated_one():
    from rotpen.scenario import fields_table

    text = (Path(__file__).parents[1] / "docs" / "scenario-fields.md").read_text()
    assert fields_table() in text, "docs/scenario-fields.md is stale: regenerate it from rotpen.scenario.fields_table()"


def test_the_readme_python_runs_as_written(tmp_path):
    """Every Python block of the README, in order in one process (later blocks use earlier
    names), except those that need the FMUs built into a folder the reader names (DIR)."""
    blocks = [b for b in re.findall(r"```python\n(.*?)```", README, re.S) if "DIR" not in b]
    assert len(blocks) >= 4
    proc = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
