"""Output sinks. Each takes :class:`onboard.rows.EstimateRow` objects through ``write`` and has
``close``.

Light sinks are re-exported here; the MAVLink and rerun sinks are imported from their
modules (``onboard.sinks.mavlink_sink``, ``onboard.sinks.rerun_sink``) so that importing
this package stays cheap and never imports rerun. A slow sink runs behind
``onboard.sinks.queued.QueuedSink`` (its own thread).
"""

from onboard.sinks.base import BatchSink, FanOut, Sink
from onboard.sinks.csv_sink import CSV_HEADER, CsvSink
from onboard.sinks.jsonl_sink import JsonlSink

__all__ = ["CSV_HEADER", "BatchSink", "CsvSink", "FanOut", "JsonlSink", "Sink"]
