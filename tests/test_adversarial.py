"""A deterministic slice of the adversarial run (fuzz/adversarial.py, issue 16): the
first 2,000 cases of seed 0, each in a forked worker with its timeout, must show no
defect (a PanicException or other BaseException, a bare non-ilc exception, a
non-finite result, a timeout, a crash) beyond the known ones listed below.

Each known defect is its own strict xfail: when the library is fixed, it passes, the
xfail fails, and it is to be removed from ``KNOWN``. A new defect in the slice fails
``test_the_slice_has_no_new_defects`` with its replay command
(``python fuzz/adversarial.py --seed 0 --replay INDEX``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fuzz"))

import adversarial  # noqa: E402

SEED, CASES = 0, 2000

#: Known defects in the slice (index -> what goes wrong): all of those found for
#: issue 16 are fixed; a new one found and not yet fixed is listed here.
KNOWN: dict[int, str] = {}


@pytest.fixture(scope="module")
def records():
    return adversarial.run_range(SEED, 0, CASES)


def test_the_slice_ran_every_case(records):
    assert [r["i"] for r in records] == list(range(CASES))
    outcomes = {r["outcome"] for r in records}
    assert "ok" in outcomes and any(o.startswith("IlcError:") for o in outcomes)


def test_the_slice_has_no_new_defects(records):
    new = [r for r in records if r["outcome"].startswith("DEFECT") and r["i"] not in KNOWN]
    lines = [f"case {r['i']} ({r['family']}): {r['outcome']} {r.get('exception', '')}: {r.get('message', r.get('where', ''))[:200]}"
             f"\n    replay: python fuzz/adversarial.py --seed {SEED} --replay {r['i']}" for r in new]
    assert not new, f"{len(new)} new defect(s):\n" + "\n".join(lines)


# (Defined only while some defect is known: an empty parameter list would be a skip.
# Case 1371, design.q_cutoff on a 3-state plant, timed out on slow machines until the
# bisection stopped recomputing the plant's side of the criterion: 3-20 s, now 0.3 s.)
if KNOWN:
    @pytest.mark.parametrize("index", [pytest.param(i, marks=pytest.mark.xfail(strict=True, reason=why), id=f"case-{i}")
                                       for i, why in sorted(KNOWN.items())])
    def test_known_defect(index):
        (rec,) = adversarial.run_range(SEED, index, index + 1)
        assert not rec["outcome"].startswith("DEFECT"), rec
