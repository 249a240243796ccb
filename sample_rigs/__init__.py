"""Sample data of DemoBlend: the humanoid sample rig, demonstration takes and the headless demo."""
