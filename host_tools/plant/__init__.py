"""The plant: penetration force laws, the paper's kinematic model and the body integrator."""
