"""tiltd: real-time control daemon for a two-DOF palm that picks objects by tilting them."""

__version__ = "0.1.0"
