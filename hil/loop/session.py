"""`Session = resolve(config)`: everything a run needs, resolved once.

`hil run`, `hil bench`, `hil node` and `hil replay` take the same resolved session, so they
cannot disagree about a period or a horizon: the inverter port (profile), our protocol and the
inverters', the fault plan, the periods and the controller configuration. A node process gets
the session as JSON (`Session.to_json`, read back by `Session.from_json`), not a command line.

The periods are resolved in one function, `controller.timing.resolve_periods` (called here by
`plan_periods`), whose result (`PeriodPlan`, frozen) is printed in the run summary
(`summary_lines`) and written to `hil run --json` (`as_dict`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, replace
from typing import Any

from controller import ControllerConfig
from controller.params import DEFAULT, Params
from controller.timing import PeriodPlan
from hil.protocol.codec import Protocol
from hil.errors import HilError
from hil.loop.config import RunConfig, controller_of, fd_bus_options, make_fault_plan, make_world, plan_periods
from hil.profiles.port import get_port


def _json_periods(periods: PeriodPlan) -> dict:
    """The plan as it reads back from JSON (tuples become lists), for the child's comparison."""
    return json.loads(json.dumps(periods.as_dict()))


@dataclass(frozen=True)
class Session:
    """A resolved run configuration (see the module docstring)."""

    config: Any  # the validated hil.loop.config.RunConfig
    port: Any  # hil.profiles.InverterPort
    protocol: Protocol  # our protocol
    inverter_protocol: Protocol  # the one the inverters speak (ours for the default profile)
    periods: PeriodPlan
    controller: ControllerConfig | None  # None: resolved for nodes without the controller
    plan: Any = None  # hil.buses.faults.FaultPlan, None without --inject
    # python-can options of every bus of the run: {"fd": True[, "data_bitrate": B]} for a CAN FD
    # profile (yric-fd), {} for classic CAN (hil.loop.config.fd_bus_options)
    bus_options: dict = dataclasses.field(default_factory=dict)

    def world(self):
        """A fresh scenario, plant and driver (the plant has state: one per use)."""
        return make_world(self.config)

    # -- to a node process and back ----------------------------------------------------------------
    def to_json(self) -> str:
        c = self.config
        fields = {f.name: getattr(c, f.name) for f in dataclasses.fields(c) if f.name != "params"}
        fields.update(log=None, processes=False, progress=False, inject=list(c.inject))
        # the real-time treatment of the child's loop: policy and priority, not the CPU (one CPU
        # for every process is no choice)
        pol = c.realtime
        fields["realtime"] = (dataclasses.asdict(replace(pol, cpu=None))
                              if pol is not None and getattr(pol, "enabled", False) else None)
        # every parameter set (vehicle, motor, stability, tyre): a sweep over the plant's
        # parameters reaches the node processes too
        return json.dumps({"config": fields, "params": dataclasses.asdict(c.params),
                           "periods": self.periods.as_dict()})

    @classmethod
    def from_json(cls, text: str) -> Session:
        """The session a parent resolved; the periods resolved here must be the parent's."""
        try:
            d = json.loads(text)
            if not isinstance(d, dict) or not {"config", "params", "periods"} <= set(d):
                raise HilError("not a session: a session is what `hil run --processes` hands its node "
                               "processes (keys config, params, periods), not a scenario or other JSON")
            fields = dict(d["config"])
            fields["inject"] = tuple(fields.get("inject") or ())
            fields["scenario_overrides"] = tuple(fields.get("scenario_overrides") or ())
            fields["imu_bias"] = tuple(fields.get("imu_bias") or (0.0, 0.0, 0.0, 0.0))
            fields["controller_options"] = tuple(fields.get("controller_options") or ())
            if fields.get("realtime") is not None:
                from hil.loop.realtime import RealtimePolicy

                fields["realtime"] = RealtimePolicy(**fields["realtime"])
            params = _params_from(d["params"])
            cfg = RunConfig(**fields, params=params)
        except (ValueError, KeyError, TypeError) as exc:
            raise HilError(f"bad session JSON: {exc}") from None
        session = resolve(cfg)
        if _json_periods(session.periods) != d.get("periods"):
            raise HilError("session JSON: the periods resolved here differ from the parent's")
        return session


def _params_from(d: dict) -> Params:
    """`controller.params.Params` from its `dataclasses.asdict` (JSON lists back to tuples)."""
    parts = {}
    for f in dataclasses.fields(Params):
        kind = type(getattr(DEFAULT, f.name))
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in d[f.name].items()}
        parts[f.name] = kind(**values)
    return Params(**parts)


def resolve(cfg, *, controller: bool = True) -> Session:
    """Validate a `hil.loop.config.RunConfig` and resolve it into a `Session`.

    `controller=False`: for node processes without the controller (`hil node inverters`): the
    session then has no controller configuration (the periods are resolved all the same)."""
    cfg.validate()
    port = get_port(cfg.profile)  # the run's one call: a bad profile is one line naming its file and line
    cfg.validate_against(port)
    periods = plan_periods(cfg, port)  # periods, MPC sample and horizon consistent (one line otherwise)
    plan = make_fault_plan(cfg, port)
    ccfg = controller_of(periods, cfg.controller, cfg.controller_options) if controller else None
    return Session(config=cfg, port=port, protocol=port.own_protocol, inverter_protocol=port.protocol, periods=periods,
                   controller=ccfg, plan=plan, bus_options=fd_bus_options(cfg, port))


def with_config(session: Session, **changes) -> Session:
    """The session of the same run with some settings changed (resolved again)."""
    return resolve(replace(session.config, **changes))
