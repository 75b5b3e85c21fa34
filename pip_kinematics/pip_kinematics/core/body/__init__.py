"""The body model: skeleton, rotations, the root-translation integrator."""
