"""One entry for a flight of either engine: `fly(cfg)` -> scenario.fly (windgpc, the MTD's
shared nonlinear model) or engine_jsbsim.fly_jsbsim (a JSBSim aircraft), by `cfg.engine`.

It sits above both so that neither imports the other (engine_jsbsim builds on scenario's
config, path and summary; scenario knows nothing of JSBSim). sitl/cli.py and sitl/demo.py fly
through here.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from sitl.engine_jsbsim import fly_jsbsim
from sitl.mavlink_out import Sink
from sitl.scenario import FlightConfig, FlightSummary
from sitl.scenario import fly as fly_windgpc


def fly(
    cfg: FlightConfig,
    *,
    stop: threading.Event | None = None,
    on_ready: Callable[[tuple[str, int] | None], None] | None = None,
    extra_sinks: tuple[Sink, ...] = (),
) -> FlightSummary:
    """Fly `cfg` with its engine (scenario.fly's arguments and outputs)."""
    cfg.validate()
    if cfg.engine == "jsbsim":
        return fly_jsbsim(cfg, stop=stop, on_ready=on_ready, extra_sinks=extra_sinks)
    return fly_windgpc(cfg, stop=stop, on_ready=on_ready, extra_sinks=extra_sinks)
