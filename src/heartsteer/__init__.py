"""heartsteer: patient-specific heart simulation with localized optimal control."""

__version__ = "0.1.0"
