"""The docs stand alone: the errata of the extracted paper the code relies on are
written in docs/maths.md, the docs that rely on one link to them, and nothing in the
repository cites a notes file outside it."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MATHS = ROOT / "docs" / "maths.md"
HEADING = "Errata of the extracted paper that the code relies on"
ANCHOR = "errata-of-the-extracted-paper-that-the-code-relies-on"


def errata():
    text = MATHS.read_text(encoding="utf-8")
    assert f"\n## {HEADING}\n" in text
    section = text.split(f"\n## {HEADING}\n", 1)[1].split("\n## ", 1)[0]
    return {int(m.group(1)): m.group(2) for m in re.finditer(r"^(\d+)\. (.*?)(?=^\d+\. |\Z)", section, re.M | re.S)}


def test_every_erratum_the_code_relies_on_is_written_out():
    found = errata()
    assert sorted(found) == list(range(1, 9))
    flat = {k: " ".join(v.split()) for k, v in found.items()}
    assert "L(k)[A(k+1) w_i(k) + v_i(k+1)]" in flat[1] and "b1 = b_L (b_A b_w + b_v)" in flat[1]
    assert "rho < 1" in flat[2]
    assert "c_g" in flat[3] and "b_A" in flat[3] and "+ b_v" in flat[3]
    assert "alpha" in flat[4]
    assert "{0, 1, ..., n}" in flat[5]
    assert "|1 - l_rate dt / (n J)| < 1" in flat[6]
    assert "L = [l2, l1]" in flat[7]
    assert "Fig. 2" in flat[8]


def test_the_docs_that_rely_on_an_erratum_link_to_it_and_the_links_resolve():
    for name in ("experiment.md", "configuration.md"):
        assert f"maths.md#{ANCHOR}" in (ROOT / "docs" / name).read_text(encoding="utf-8"), name
    for path in [*(ROOT / "docs").glob("*.md"), ROOT / "README.md"]:
        for target in re.findall(r"\]\(([^)\s]*#" + ANCHOR + r")\)", path.read_text(encoding="utf-8")):
            file = target.split("#")[0]
            assert (path.parent / file).resolve() == MATHS.resolve() if file else path == MATHS, (path, target)


def test_nothing_cites_a_notes_file_outside_the_repository():
    cited = re.compile(r"NOTES\.md|\bthe (paper |reading )?notes\b|shared/paper|wang1998-ilc", re.I)
    files = [ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "python").rglob("*.py"),
             *(ROOT / "rust").rglob("*.rs"), *(ROOT / "examples").glob("*")]
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in files if p.is_file()
            for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1) if cited.search(line)]
    assert hits == []
