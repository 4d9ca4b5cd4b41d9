"""An example third-party suite package (README, "Add your own suite")."""
