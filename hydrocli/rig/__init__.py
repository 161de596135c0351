"""The rig: its own commands (serve a virtual rig, check a device)."""
