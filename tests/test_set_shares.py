"""benchmarks/device/set_shares.py: per-set limits of an evaluation call follow what each set has left."""
import json

import pytest
import script_module  # tests/script_module.py

ss = script_module.load("benchmarks/device/set_shares.py")


def test_needs_that_fit_get_their_need_and_the_slack_in_proportion():
    got = ss.shares([160, 0, 80], 300, rate=1.6, startup=10)  # needs 110, 0, 60 of 300
    assert got[1] == 0
    assert sum(got) <= 300 and got[0] == int(110 * 300 / 170) and got[2] == int(60 * 300 / 170)


def test_needs_over_the_call_split_by_remaining_problems():
    assert ss.shares([806, 470, 413], 500) == [int(806 * 500 / 1689), int(470 * 500 / 1689), int(413 * 500 / 1689)]


def test_all_done_and_bad_input():
    assert ss.shares([0, 0], 400) == [0, 0]
    with pytest.raises(ValueError, match="rate > 0"):
        ss.shares([1], 10, rate=0)


def test_first_folder_with_a_summary_wins(tmp_path, capsys):
    warm, committed = tmp_path / "warm", tmp_path / "committed"
    for folder, s, done in ((warm, "hybrid", 1700), (committed, "hybrid", 994), (committed, "global", 1330)):
        (folder / s).mkdir(parents=True)
        (folder / s / "summary.json").write_text(json.dumps({"problems_done": done, "problems_total": 1800}))
    assert ss.main(["1000", "hybrid,global,both", str(warm), str(committed), "--rate", "1", "--startup", "0",
                    "--first-extra", "0"]) == 0
    # remaining 100, 470, 1800 (both has no summary): needs 2,370 s > 1,000, so split by problems
    assert capsys.readouterr().out.strip() == ",".join(str(int(r * 1000 / 2370)) for r in (100, 470, 1800))


def test_the_first_set_left_pays_for_the_compiles():
    """Session 22's third call: 175 / 89 / 69 left in 233 s. The first set with problems left needs first_extra
    more; when the needs do not fit it gets that first and the rest is split by problems."""
    got = ss.shares([0, 175, 89, 69], 233, rate=1.6, startup=10, first_extra=30)  # needs 0, 149.4, 65.6, 53.1
    assert got[0] == 0 and got[1] == int(30 + 175 * 203 / 333) and got[2] == int(89 * 203 / 333)
    assert sum(got) <= 233
    fits = ss.shares([0, 16, 16], 100, rate=1.6, startup=10, first_extra=30)  # needs 0, 50, 20 of 100
    assert fits == [0, int(50 * 100 / 70), int(20 * 100 / 70)]
    assert ss.shares([40, 0], 20, rate=1, startup=0, first_extra=30) == [20, 0]  # extra capped at the call
    with pytest.raises(ValueError, match="first_extra >= 0"):
        ss.shares([1], 10, first_extra=-1)
