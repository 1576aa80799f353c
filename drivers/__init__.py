"""Everything that talks to something outside: vehicles, mocap, gamepads (later issues)."""
