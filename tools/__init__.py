"""The command-line tools (console scripts `rienet-*` in pyproject.toml; `python tools/X.py` works too)."""
