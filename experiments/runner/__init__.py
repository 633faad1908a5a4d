"""The reproduction: its runner (reproduce.py), settings (protocols.py) and figures."""
