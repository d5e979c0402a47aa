"""The one override mechanism (--set) and the results tables built from a world's entry."""
import pytest

from shared.overrides import OverrideError, apply_overrides, parse_overrides
from sim_client.evaluate import plan_overrides
from sim_client.tables import average, format_comparison, format_table

BASE = {"critic": {"steps": 100, "tau": 0.005, "known_reward": False, "mask_kind": "stretch"},
        "plan": {"demo_speeds": [1.0], "n_candidates": 32}, "seed": 0}


def test_parse_and_apply_with_types():
    over = parse_overrides(["critic.steps=2000", "critic.tau=1", "critic.known_reward=true",
                            "critic.mask_kind=mixed", "plan.demo_speeds=[0.8, 1.2]"])
    out = apply_overrides(BASE, over)
    assert out["critic"] == {"steps": 2000, "tau": 1.0, "known_reward": True, "mask_kind": "mixed"}
    assert out["plan"]["demo_speeds"] == [0.8, 1.2] and BASE["critic"]["steps"] == 100   # a copy
    assert isinstance(out["critic"]["tau"], float) and isinstance(out["critic"]["steps"], int)


@pytest.mark.parametrize("item, msg", [
    ("critic.stepz=1", "unknown config field 'critic.stepz'; fields of critic: known_reward, mask_kind, steps, tau"),
    ("nope.x=1", "unknown config section 'nope'"),
    ("critic.steps=abc", 'critic.steps: expected a value like 100, got "abc"'),
    ("critic.steps=1.5", "critic.steps: expected a value like 100, got 1.5"),
    ("critic.known_reward=1", "critic.known_reward: expected a value like false, got 1"),
])
def test_apply_errors_name_the_known_fields(item, msg):
    with pytest.raises(OverrideError) as e:
        apply_overrides(BASE, parse_overrides([item]))
    assert msg in str(e.value)


def test_parse_errors():
    with pytest.raises(OverrideError, match="SECTION.FIELD=VALUE"):
        parse_overrides(["steps=3"])
    with pytest.raises(OverrideError, match="SECTION.FIELD=VALUE"):
        parse_overrides(["critic.steps"])


def test_eval_takes_plan_settings_only():
    assert plan_overrides(["plan.n_candidates=64"]) == {"n_candidates": 64}
    with pytest.raises(OverrideError, match="only test-time settings"):
        plan_overrides(["critic.steps=3"])


def _res(ret, steps, goal, **kw):
    return {"return_mean": ret, "return_std": 1.0, "steps_mean": steps, "steps_std": 2.0, "goal_rate": goal, **kw}


def test_table_uses_the_world_columns_and_paper_figures():
    results = {"T1": _res(172.15, 147.27, 1.0), "T2": _res(143.7, 147.06, 0.5)}
    table = format_table("maze2d", results)
    assert "172.15±1.00" in table and "147.27±2.00" in table and "100%" in table and "50%" in table
    assert "163.97±67.11 / 186.92±66.85 / 89%" in table       # the paper's MSTT row, from the world entry
    assert "   120   " in table                               # the Steps floor of T1


def test_comparison_has_a_row_per_method_and_the_average():
    by = {"mstt": {"T1": _res(170.0, 150.0, 1.0), "T2": _res(130.0, 160.0, 0.9)},
          "bc": {"T1": _res(0.0, 350.0, 0.0), "T2": _res(2.0, 348.0, 0.1)}}
    text = format_comparison("maze2d", by)
    assert "maze2d Average" in text
    avg = average(by["mstt"])
    assert avg["return_mean"] == pytest.approx(150.0) and avg["goal_rate"] == pytest.approx(0.95)
    line = next(ln for ln in text.splitlines() if ln.startswith("bc ") and "350.00" in ln)
    assert "(0.0±0.0)" in line and "(350.0±0.0)" in line
    assert any(ln.startswith("mstt") and "150.00 (140.35)" in ln for ln in text.splitlines())
