"""Bridges to other RL libraries: Stable-Baselines3 (`sb3`: the TIRL plug-in; `sb3_import`: SB3 models as tirl runs).

Submodules are imported on use, so tirl itself does not need Stable-Baselines3.
"""
