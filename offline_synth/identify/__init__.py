"""Identification of an airframe's moment coefficients from flight logs (issue #16).

``python -m offline_synth identify``: flight_log (logs through the runtime's decoders) ->
maneuvers (excitation windows) -> equations (gust-free moment equations, servo model) ->
fourier and regression (frequency-domain equation error, coloured-residual covariance) -> run
(servo search, conversion, delta-method sigmas) -> output (airframe TOML, JSON report).
docs/identification-flight.md says how to fly for it and what it can and cannot identify.
"""
