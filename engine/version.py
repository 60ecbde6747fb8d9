"""Engine version recorded in every log."""

ENGINE_VERSION = "0.1.0"
