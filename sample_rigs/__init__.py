"""Sample data of DemoBlend: the synthetic performer and its demonstration takes, the headless
set-up and demo. (The sample rig's bone table is in the core: `demoblend_addon/humanoid.py`.)"""
