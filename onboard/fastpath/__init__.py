"""The columnar tlog replay: an optimisation of the per-record path, kept in one place.

The per-record path (onboard.mavlink.decode.Decoder.feed -> onboard.estimator.Estimator.feed ->
the sinks' write) is the definition of what a replay produces. Everything here computes the same
rows faster on the clean stretches of a tlog: frames found and checked as whole numpy arrays
(columns, vectorized), fed to the estimator as columns and stepped many filter steps at a time
(feed: Estimator.feed_columns; rows: the rows of many steps at once).
The equality tests (tests/onboard/test_replay_columns.py, test_replay_batches.py) hold the two
paths to the same rows and summary. See ARCHITECTURE.md, "The replay fast path".
"""
