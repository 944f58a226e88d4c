"""Training-side code for the models beyond the grasp CNN (the ``train`` extra). :mod:`policy.training.scenes` renders sim
scenes and scores task-map sources (sapien, onnxruntime; no torch); :mod:`policy.training.taskmap` trains and exports the
task-map network (torch). Importing this package imports neither."""
