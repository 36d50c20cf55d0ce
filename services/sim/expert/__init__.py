"""The expert pilot (the demonstrator): ground truth in, unicycle commands out.

`ExpertPilot(task, PilotConfig(), seed)`; `reset(state, seed)` per episode, then
`act(state) -> PilotAction` per 0.1 s step. See pilot.py for the parts.
"""

from services.sim.expert.config import WIZARD_ACTIONS, PilotConfig
from services.sim.expert.pilot import ExpertPilot, PilotAction

__all__ = ["WIZARD_ACTIONS", "ExpertPilot", "PilotAction", "PilotConfig"]
