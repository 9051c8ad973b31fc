"""Environments for simulators outside irl (AirSim)."""
