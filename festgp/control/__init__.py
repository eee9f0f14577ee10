"""Controllers that the closed-loop runner drives: a common interface and the baselines."""
