"""An example third-party adapter package (README, "Add your own world model")."""
