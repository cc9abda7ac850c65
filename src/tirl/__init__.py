"""tirl: Transformed Input-robust Reinforcement Learning.

Data flows one way: env -> normalizer -> (attack) -> transform -> actor -> env.
"""

__version__ = "0.1.0"
