"""The emulated Wi-Fi's spec (spec.py): pure, so the config can validate it; the emulator plays it (emulator/link_net.py)."""
