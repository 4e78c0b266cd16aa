"""offline_synth: airframe -> trim -> linearization with uncertainty -> gPC Galerkin system ->
H-infinity gain -> gain file.

Of onboard it imports only the gain-file contract (onboard.gain_file, onboard.errors) and the
log readers; nothing of sitl or study. See ARCHITECTURE.md, "Offline: airframe to gain file".
"""
