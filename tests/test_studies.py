"""The study recipes (studies/): each is in the index with a section of docs/results.md (or, for
a superseded study, its entry in docs/history.md) that exists, and every shell recipe takes its folders as arguments: none built in, a usage line
and exit code 2 without them."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
RECIPES = sorted(STUDIES.glob("*.sh"))


def test_the_index_names_every_study_and_its_section():
    index = (STUDIES / "README.md").read_text()
    rows = [line for line in index.splitlines() if line.startswith("| `")]
    listed = {re.match(r"\| `([\w.]+)", row).group(1) for row in rows}
    assert listed == {p.name for p in STUDIES.iterdir() if p.name != "README.md"}
    headings = [h[3:] for h in (ROOT / "docs/results.md").read_text().splitlines() if h.startswith("## ")]
    headings += re.findall(r"\*\*(.+?)\*\*", " ".join((ROOT / "docs/history.md").read_text().split()))
    for row in rows:
        sections = re.findall(r'"([^"]+)"', row.rsplit("|", 2)[1])
        assert sections, row
        for s in sections:  # a heading, or the part of one after a heading's colon
            assert any(h.startswith(s) or f": {s}" in h for h in headings), (s, row)


@pytest.mark.parametrize("recipe", RECIPES, ids=[p.name for p in RECIPES])
def test_a_recipe_takes_its_folders_as_arguments(recipe, tmp_path):
    code = [line for line in recipe.read_text().splitlines() if not line.lstrip().startswith("#")]
    assert not [line for line in code if "runs/" in line], "a runs/ path built in"
    r = subprocess.run(["bash", str(recipe)], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith(f"usage: bash studies/{recipe.name} ") and not r.stdout
    assert not list(tmp_path.iterdir())
