"""The serve simulator: flight physics, serve machine, stereo renderer, ground truth.

Simulator-only code; the analysis pipeline never imports it.
"""
