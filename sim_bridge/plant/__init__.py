"""Plants the simulator flies: the paper's discrete linear model and the nonlinear 6-DOF model."""
