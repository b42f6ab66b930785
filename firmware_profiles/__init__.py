"""Firmware profiles: one TOML file per motor firmware (data, read by tiltd.motor.profiles)."""
