"""offline_synth package."""
