"""SAC agent (Haarnoja et al. 2018) with the transformation on the actor's input only."""
