"""Reference controllers for the pbc-envs tasks, all with stable-baselines3's ``predict`` protocol."""

from baselines.pbc_formation import PBCFormation as PBCFormation
from baselines.pbc_stabilizer import PBCStabilizer, StabilizerGains
from baselines.pbc_tracker import PBCTracker, TrackerGains
from baselines.policy import ObservationPolicy

__all__ = ["PBCStabilizer", "PBCTracker", "StabilizerGains", "TrackerGains", "ObservationPolicy"]
