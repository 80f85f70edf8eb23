"""The paper's baselines, each a planner for ``cdmp bench`` on the shared parts of cdmp."""
