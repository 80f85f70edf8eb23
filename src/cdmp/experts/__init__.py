"""OMPL-backed experts: planning, shortcutting, smoothing, resampling."""

from cdmp.experts.ompl_planner import PLANNERS, ExpertConfig, OMPLExpert, seed_ompl

__all__ = ["PLANNERS", "ExpertConfig", "OMPLExpert", "seed_ompl"]
