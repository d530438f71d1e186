"""Robot model: the Gen3 description, kinematics, link meshes and their geometry."""
