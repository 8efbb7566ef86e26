"""The README's example runs as written: its one ``python`` block, in a fresh interpreter, collects
transitions, fits, shapes and checks F (its closing assertion), prints its diagnostics, and loads
none of the extras' packages (the light install's check, ``tests/test_install.py``)."""

import re
from pathlib import Path

import pytest

from tests.test_install import loaded_after

README = Path(__file__).resolve().parents[2] / "README.md"


def example() -> str:
    """The README's ``python`` block (there is exactly one)."""
    blocks = re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.M | re.S)
    assert len(blocks) == 1, f"the README holds {len(blocks)} python blocks, not one"
    return blocks[0]


def test_the_readme_holds_one_example_of_the_shaper():
    code = example()
    assert "dcnjax.make_shaper(" in code and "dcnjax.Transitions(" in code and "+ step.F" in code
    assert code.rstrip().splitlines()[-1].startswith("assert ")


@pytest.mark.slow
def test_the_readme_example_runs_and_loads_no_package_of_the_extras():
    # The example's last line asserts F finite and every transition in G; loaded_after fails on
    # a non-zero exit, and gives the extras' packages left in sys.modules.
    code = example() + "\nassert 0 < float(step.stats['potential_return_spearman']) <= 1 and all(step.ok.values())\n"
    assert loaded_after(code) == set()
