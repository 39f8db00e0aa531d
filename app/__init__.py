"""The study app: `python -m app serve` (see README, "The study app")."""
