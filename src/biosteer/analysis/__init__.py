"""Analysis of recorded runs: closed forms, shape variables, metrics."""
