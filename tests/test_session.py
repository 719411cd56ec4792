"""hil.loop.session: one resolution of a run, handed to node processes as JSON."""

from __future__ import annotations

import json

import pytest

from hil.errors import HilError
from hil.loop.runner import RunConfig
from hil.loop.session import Session, plan_periods, resolve


def test_default_periods_are_the_protocols_and_the_papers():
    p = resolve(RunConfig()).periods
    assert (p.tick_s, p.controller_period_s, p.command_period_s, p.mpc_sample_s) == (0.002, 0.002, 0.002, 0.001)
    assert (p.np, p.nc, p.hold) == (50, 10, 2)
    assert p.horizon_s == pytest.approx(0.050)


def test_the_session_holds_the_one_resolution_of_controller_timing():
    """The session's periods are `controller.timing.resolve_periods`'s plan, and its controller
    configuration is that plan's: a long period keeps the 50 ms horizon as a time (fewer moves,
    nothing stretched); a period longer than the horizon is refused (one line)."""
    from controller.timing import resolve_periods

    s = resolve(RunConfig(controller_period=0.010, tick=0.002))
    assert s.periods == resolve_periods(0.002, 0.010, 0.001, tick_s=0.002, command_source="profile yric")
    assert (s.periods.np, s.periods.nc, s.periods.hold) == (50, 5, 10)
    assert s.controller == s.periods.controller_config("yric")
    assert (s.controller.np, s.controller.nc, s.controller.period) == (50, 5, 0.010)
    with pytest.raises(HilError, match="longer than the MPC horizon"):
        plan_periods(RunConfig(controller_period=0.060, tick=0.020))


def test_session_json_round_trip_keeps_every_setting():
    s = resolve(RunConfig(scenario="sine", speed_kmh=60.0, mu=0.4, controller="dyc", duration=1.5,
                          inject=("drop:INV_*_STATUS:0.1",), profile="hx400"))
    back = Session.from_json(s.to_json())
    for name in ("scenario", "speed_kmh", "mu", "controller", "duration", "inject", "profile", "tick", "mpc_dt"):
        assert getattr(back.config, name) == getattr(s.config, name)
    assert back.config.params == s.config.params
    assert back.periods == s.periods and back.controller == s.controller
    assert back.port is s.port and back.inverter_protocol is s.inverter_protocol


def test_session_json_carries_every_parameter_set_not_only_the_stability_bounds():
    """A sweep over the plant (a heavier car, a weaker motor, another tyre) reaches a node process:
    the child's parameters are the parent's, set by set."""
    from dataclasses import replace

    from controller.params import DEFAULT

    params = replace(DEFAULT, vehicle=replace(DEFAULT.vehicle, m=1650.0, h=0.80),
                     motor=replace(DEFAULT.motor, peak_torque=500.0),
                     tyre=replace(DEFAULT.tyre, fnomin=4000.0),
                     stability=replace(DEFAULT.stability, safety_factor=0.6))
    s = resolve(RunConfig(params=params))
    back = Session.from_json(s.to_json())
    assert back.config.params == params and back.config.params != DEFAULT
    assert back.config.params.vehicle.m == 1650.0 and back.config.params.motor.peak_torque == 500.0


def test_a_child_that_would_resolve_other_periods_refuses():
    d = json.loads(resolve(RunConfig()).to_json())
    d["periods"]["controller_period_s"] = 0.005
    with pytest.raises(HilError, match="differ"):
        Session.from_json(json.dumps(d))
    with pytest.raises(HilError, match="not a session"):  # a scenario file given as the session: 'config' before
        Session.from_json("{}")
    with pytest.raises(HilError, match="bad session JSON"):
        Session.from_json("{not json")


def test_can_fd_session_carries_its_protocol_period_and_bus_options_to_a_child():
    """A CAN FD run (profile yric-fd, a data bit rate): the session's own protocol is the FD DBC,
    its periods are 1 ms from controller.timing, and a node process resolving the JSON opens its
    buses with the same fd=True / data_bitrate (no rebuilt command line in between)."""
    cfg = RunConfig(profile="yric-fd", tick=0.001, data_bitrate=8_000_000)
    s = resolve(cfg)
    assert "VEH_SENSORS" in s.protocol.names and "VEH_IMU" not in s.protocol.names
    assert s.protocol is s.inverter_protocol  # one DBC for the whole FD run
    assert s.periods.command_period_s == pytest.approx(0.001)
    assert s.periods.controller_period_s == pytest.approx(0.001)
    assert s.bus_options == {"fd": True, "data_bitrate": 8_000_000}
    child = Session.from_json(s.to_json())
    assert child.bus_options == s.bus_options and child.protocol is s.protocol
    assert child.periods == s.periods
    classic = resolve(RunConfig())
    assert classic.bus_options == {} and "VEH_IMU" in classic.protocol.names
    with pytest.raises(HilError, match="classic CAN"):
        resolve(RunConfig(data_bitrate=5_000_000))  # a data bit rate on a classic profile: refused


def test_a_run_looks_its_inverter_port_up_once(monkeypatch, tmp_path):
    # `resolve` builds the port once and everything after it (the tick check, the periods, the
    # fault plan, the bus options, the nodes) takes the session's: count every call of
    # `get_port` through every module that imported it, over a whole (short) run.
    import sys

    from hil.loop.runner import run
    from hil.profiles import port as port_mod

    real = port_mod.get_port
    calls = []

    def counting(*a, **kw):
        calls.append(a)
        return real(*a, **kw)

    for mod in list(sys.modules.values()):
        if getattr(mod, "get_port", None) is real:
            monkeypatch.setattr(mod, "get_port", counting)
    resolve(RunConfig(profile="hx400", inject=("drop:HX_FEEDBACK_*:0.1",)))
    assert len(calls) == 1
    calls.clear()
    res = run(RunConfig(duration=0.02))
    assert res.error is None and len(calls) == 1
    calls.clear()
    run(resolve(RunConfig(duration=0.02)))  # the runner takes a resolved session as it is
    assert len(calls) == 1
