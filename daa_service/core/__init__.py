"""The shared core: SI units only, used by both the runtime and the simulator."""
