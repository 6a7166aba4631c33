"""scripts/greedy_agreement.py: the states a reference policy flies, scored by others."""

import json

from scripts.greedy_agreement import main
from tests.support.policies import shipped_policy


def test_a_policy_agrees_with_itself_and_another_policy_differs(capsys, tmp_path):
    nmac = str(shipped_policy("general-nmac"))
    f3442 = str(shipped_policy("general-f3442"))  # same observation size and actions, other weights
    assert main(["--reference", nmac, nmac, f3442, "--encounters", "4"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["states"] > 4
    assert report["agreement"][nmac] == {"all": 1.0, "gap_below_1": 1.0}
    assert report["agreement"][f3442]["all"] < 1.0


def test_a_missing_policy_is_one_readable_line(capsys, tmp_path):
    assert main(["--reference", str(tmp_path), str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
