"""experiments/respaced_w_probe.py: the discordant groups it picks and how it counts them (the planning itself is
evaluate's, tested there)."""
import script_module  # tests/script_module.py

wp = script_module.load("experiments/respaced_w_probe.py")


def _r(index, scene, ok, start=28):
    return {"index": index, "scene_type": scene, "success_paper": ok, "start_step": start}


def test_picks_the_first_discordant_problems_of_each_group_in_set_order():
    default = {"a": _r(5, "cubby", True), "b": _r(1, "cubby", True), "c": _r(3, "merged_cubby", True),
               "d": _r(2, "dresser", False), "e": _r(4, "dresser", False), "f": _r(0, "tabletop", True),
               "g": _r(6, "cubby", True), "x": _r(7, "cubby", True)}
    chain = {"a": _r(5, "cubby", False), "b": _r(1, "cubby", False), "c": _r(3, "merged_cubby", False),
             "d": _r(2, "dresser", True), "e": _r(4, "dresser", True), "f": _r(0, "tabletop", False),
             "g": _r(6, "cubby", True)}  # x is not shared; f is lost but in a scene not asked for; g is concordant
    lost, won = wp.discordant(default, chain, {"cubby", "merged_cubby"}, {"dresser"}, 2, 5)
    assert lost == ["b", "c"] and won == ["d", "e"]
    assert wp.discordant(default, chain, {"tabletop"}, set(), 9, 9) == (["f"], [])


def test_tally_counts_solved_and_the_median_start_of_the_records_present():
    recs = {"a": _r(0, "cubby", True, 20), "b": _r(1, "cubby", False, 30), "c": _r(2, "cubby", True, 0)}
    assert wp.tally(recs, ["a", "b", "c", "zz"]) == {"n": 3, "solved": 2, "median_start": 20}
    assert wp.tally(recs, ["zz"]) == {"n": 0, "solved": 0, "median_start": None}
    res = {"default": "D", "chain": "C", "steps": 32, "set": "both", "k": 8, "w_control": 0.01,
           "lost_scenes": ["cubby"], "won_scenes": ["dresser"], "provenance": {},
           "rows": [{"w": 0.01, "lost": wp.tally(recs, ["a", "b"]), "won": wp.tally(recs, ["c"])},
                    {"w": 0.04, "lost": wp.tally(recs, ["a"]), "won": wp.tally(recs, [])}]}
    md = wp.markdown(res)
    assert "| 0.01 | 1.0 | 1 / 2 | 1 / 1 | 25.0, 0 |" in md and "| 0.04 | 4.0 | 1 / 1 | 0 / 0 |" in md
