"""Control laws: the paper's Propositions 1 and 2."""

from flexsync.controllers.paper import PaperController, proposition1, proposition2

__all__ = ["PaperController", "proposition1", "proposition2"]
