"""The what-if cars of benchmarks/paper_tradeoff.py are the cars their labels say.

Each what-if plant changes only the fields it names, for the plant and the controller's model
alike (one `Params`); the understeer cars hit eq. 16's stability factor they claim, from the
rear axle's cornering stiffness alone; the default plant is Table 1's; a wrong plant name is a
one-line refusal.
"""

from __future__ import annotations

from dataclasses import fields

import pytest

from controller.params import DEFAULT
from tests.benchmark_module import load_benchmark


pt = load_benchmark("paper_tradeoff")
TABLE1_K = DEFAULT.vehicle.stability_factor


def test_the_default_plant_is_table_1():
    assert pt.params_of("table1") is DEFAULT
    assert TABLE1_K == pytest.approx(1.5614e-3, rel=1e-4)  # the value docs/controller.md quotes


@pytest.mark.parametrize("plant, factor", [("understeer-0.5", 0.5), ("neutral-steer", 0.0)])
def test_understeer_cars_have_the_stability_factor_they_claim_by_kr_alone(plant, factor):
    v = pt.params_of(plant).vehicle
    assert v.stability_factor == pytest.approx(factor * TABLE1_K, abs=1e-12)
    changed = {f.name for f in fields(v) if getattr(v, f.name) != getattr(DEFAULT.vehicle, f.name)}
    assert changed == {"kr"}
    assert v.kr < 0 and abs(v.kr) < abs(DEFAULT.vehicle.kr)  # softer rear axle, paper's sign
    # the label quotes the value actually used
    assert f"{v.kr:.0f}" in pt.PLANTS[plant][1]


def test_every_what_if_plant_changes_only_vehicle_fields_it_names():
    for name, (overrides, what) in pt.PLANTS.items():
        p = pt.params_of(name)
        assert p.motor == DEFAULT.motor and p.tyre == DEFAULT.tyre and p.stability == DEFAULT.stability
        for f in fields(p.vehicle):
            if f.name not in overrides:
                assert getattr(p.vehicle, f.name) == getattr(DEFAULT.vehicle, f.name), (name, f.name)
        assert name == "table1" or what.startswith("what-if:")


def test_the_plant_table_lists_every_plant_with_its_stability_factor():
    table = pt.plant_markdown()
    for name in pt.PLANTS:
        row = next(line for line in table.splitlines() if line.startswith(f"| `{name}` |"))
        assert row.rstrip(" |").endswith(f"{pt.params_of(name).vehicle.stability_factor:.2e}")


def test_an_unknown_plant_is_one_line_and_exit_2(capsys):
    assert pt.main(["--plant", "no-such-car"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown plant 'no-such-car'" in err[0]


def test_the_paper_own_joint_condition_read_from_its_tables():
    """Table 5's dlc case 1 (DYC 0.07, YRIC 0.16 deg RMS sideslip) fails on sideslip; Table 7's
    fishhook case 3 (1.69 / 0.47 deg; +1.55 / -0.88 deg/s) holds both; 6 of the 12 cells hold."""
    from hil.report.paper import paper_own_joint, paper_own_joint_markdown

    cells = {(c["maneuver"], c["case"]): c for c in paper_own_joint()}
    assert len(cells) == 12
    assert not cells[("dlc", 1)]["yric_beta_le_dyc"]
    assert cells[("fishhook", 3)]["yric_beta_le_dyc"] and cells[("fishhook", 3)]["yric_rerr_le_dyc"]
    assert not cells[("fishhook", 1)]["yric_rerr_le_dyc"]  # |-2.33| > |+1.23|
    assert sum(c["yric_beta_le_dyc"] and c["yric_rerr_le_dyc"] for c in cells.values()) == 6
    assert "in 6 of 12 cells" in paper_own_joint_markdown()


@pytest.mark.parametrize("variant, roll_yaw, every_mode", [
    ("roll-yaw-yaw-x0.01-wltr-x6", True, False),
    ("yaw-always-yaw-x0.03-wltr-x5", False, True),
    ("yric-yaw-x0.01-wltr-x5", False, False),
])
def test_a_yaw_scaled_variant_builds_the_controller_its_name_says(variant, roll_yaw, every_mode):
    """S scales Table 4's yaw weights (0.2, 20) for YRIC and the DYC it is judged against alike;
    the W_LTR factor and the beyond-Table-4 switch are the only other settings."""
    from hil.loop.runner import RunConfig, controller_config

    kind, options, horizon, dyc = pt.VARIANTS[variant]
    scale = float(variant.split("-yaw-x")[1].split("-")[0])
    factor = float(variant.rsplit("-x", 1)[1])
    cfg = controller_config(RunConfig(controller=kind, controller_options=options))
    assert kind == "yric" and horizon is None
    assert (cfg.w_beta, cfg.w_yaw_rate) == pytest.approx((0.2 * scale, 20.0 * scale))
    assert cfg.ltr_weight_scale == factor
    assert (cfg.roll_mode_yaw_weights, cfg.yaw_weights_every_mode) == (roll_yaw, every_mode)
    dkind, doptions, _, _ = pt.VARIANTS[dyc]
    dcfg = controller_config(RunConfig(controller=dkind, controller_options=doptions))
    assert dkind == "dyc" and (dcfg.w_beta, dcfg.w_yaw_rate) == (cfg.w_beta, cfg.w_yaw_rate)
