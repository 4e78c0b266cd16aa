"""onboard: the runtime. MAVLink (live or from logs) in, wind mean and variance out, every step.

Imports numpy and pymavlink only (pyulog, rerun-sdk and mavsdk lazily, when asked for), and
nothing of offline_synth, sitl or study. The data flow (sources -> mavlink decoder -> pipeline ->
estimator -> sinks) and where each kind of change goes: ARCHITECTURE.md, "Onboard".
"""
