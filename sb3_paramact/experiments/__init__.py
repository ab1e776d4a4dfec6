"""The comparison protocol: run specs, one run's training and testing, the grid's backends, the report."""
