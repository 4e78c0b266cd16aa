"""Output sinks. Each takes :class:`EstimateRow` objects through ``write`` and has ``close``.

Light sinks are re-exported here; the MAVLink and rerun sinks are imported from their
modules (``onboard.sinks.mavlink_sink``, ``onboard.sinks.rerun_sink``) so that importing
this package stays cheap and never imports rerun.
"""

from onboard.sinks.base import EstimateRow, FanOut, Sink
from onboard.sinks.csv_sink import CSV_HEADER, CsvSink
from onboard.sinks.jsonl_sink import JsonlSink

__all__ = ["CSV_HEADER", "CsvSink", "EstimateRow", "FanOut", "JsonlSink", "Sink"]
