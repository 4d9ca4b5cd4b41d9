"""Built-in profiles (smoke, quick, paper) as TOML data files; loaded by ``harness.config``."""
