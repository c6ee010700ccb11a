"""Simulation side: PX4-SITL-style MAVLink emulator, offline numerical simulator, scenario runner."""
