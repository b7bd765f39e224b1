"""The blimp models of chapter 2: the 6-DOF plant (sixdof), the simplified models (nominal), their
parameters and parameter files (params), disturbances and the simulated sensors. On the base only."""
