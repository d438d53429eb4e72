"""Pure numpy implementation of Hsu & Fong (2001): kinematics, statics, gyro orientation,
hydraulic model, controllers, trajectories, the off-line safety check, and the real-time loop.

Mathematics modules never import the server, viser or the network. Units: cm, kgf, s, V;
angles in radians inside the core, degrees at the interfaces.
"""
