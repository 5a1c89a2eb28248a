"""promplan.geometry: robot models, kinematics, CLIK, scenes, collision, MuJoCo validation."""
