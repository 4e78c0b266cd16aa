"""sitl: the nonlinear MTD in gusty wind, flown by a small autopilot, streaming PX4-like MAVLink.

In-process API:
    from sitl import FlightConfig, fly, stream_udp
    summary = fly(FlightConfig(scenario="passes", seed=1, duration_s=300,
                               tlog_path="p.tlog", truth_path="p.csv"))
    stream_udp(FlightConfig(duration_s=600), ("127.0.0.1", 14540), stop=threading.Event())

Imports offline_synth (the shared model) and nothing of study; see ARCHITECTURE.md,
"Simulation".
"""

from sitl.flight import fly
from sitl.scenario import SCENARIOS, FlightConfig, FlightSummary, stream_udp

__all__ = ["SCENARIOS", "FlightConfig", "FlightSummary", "fly", "stream_udp"]
