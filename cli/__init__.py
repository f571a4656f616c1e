"""bhq command-line interface and the run-time it drives."""
