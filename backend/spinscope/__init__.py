"""spinscope: table-tennis spin measurement from a synchronised stereo camera pair."""

__version__ = "0.1.0"
