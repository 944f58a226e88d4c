"""SAPIEN-simulated stand-ins for every HAL device (needs the ``sim`` extra). Importing this package imports no sapien.

The pieces, and how a trial uses them (see :mod:`hal.sim.trial` for a complete scripted trial)::

    world = SimWorld(SimWorldConfig())                  # one per process/worker; reused across trials
    gripper = SimGripper(SimGripperConfig(), world=world)    # or hal.registry.create("gripper", {"type": "sim"}, world=world)
    arm = SimArm(SimArmConfig(), world=world)
    tactile = SimTactileArray(SimTactileConfig(), world=world)
    camera = SimDepthCamera(SimCameraConfig(), world=world)
    oracle = Oracle(world)
    world.reset(0); [d.connect() for d in (gripper, arm, tactile, camera)]
    for seed in seeds:
        info = world.reset(seed)          # new scene, same devices; the hand is open at home, the taxels tared
        frame = camera.capture(); heat = camera.task_map("pour")
        ...                               # arm.move_to / gripper.grasp / tactile.read / arm.lift advance simulated time
        oracle.grasp_success(k, z_before_m=..., lift_m=0.5); oracle.task_success("pour", oracle.contacts(), k)

Modules: :mod:`~hal.sim.world` (scene, stepping, contacts, divergence), :mod:`~hal.sim.objects` (procedural objects with
task-labelled parts, held-out splits), :mod:`~hal.sim.gripper`, :mod:`~hal.sim.arm`, :mod:`~hal.sim.tactile`,
:mod:`~hal.sim.camera` (HAL devices), :mod:`~hal.sim.oracle` (ground truth), :mod:`~hal.sim.config` (every parameter),
:mod:`~hal.sim.trial` (a rig of all of them and the scripted grasp trial), :mod:`~hal.sim.sapien_setup` (the one sapien import).
"""
