"""Rigid-body dynamics of eq. (1): the model (M, C, G, Jacobian), friction (eq. 2),
the regressor, the inertial parameters and URDF I/O."""
