"""The simulated world, the lowest layer: graspable objects as data (``objects``), the compiled
MuJoCo scene and its static facts (``scene``), the gripper's proximity and contact sensors
(``sensors``), the depth camera's grasp target (``perception``) and the MJCF files of the
gripper and the table (``assets/``). Nothing here knows of a controller, an engine or a sweep.
"""
