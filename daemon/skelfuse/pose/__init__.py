"""Pose: BlazePose on the host (onnxruntime) and the models it runs (``convert``, ``build``)."""
