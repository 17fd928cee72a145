"""One :class:`panel.viewable.Viewer` per step of the app, all over one AppState."""
from .animation import AnimationView
from .contour import ContourView
from .ensemble import EnsembleView
from .fall import FallView
from .patient import PatientView
from .qa import QAView
from .report import ReportView
from .stress import StressView

__all__ = ["PatientView", "ContourView", "FallView", "AnimationView", "StressView", "ReportView", "EnsembleView", "QAView"]
