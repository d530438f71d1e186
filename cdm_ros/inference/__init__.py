"""The CDM estimator without ROS: ONNX networks, sampling, Algorithm 2's history, physics.

`engine` (CDMEngine: SDF + classifier + the model card's sampler over onnxruntime, with
the history), `model_files` (the exported models and their card), `surface_refiner`
(Levenberg-Marquardt along the link surfaces), `refinement` (which candidates to refine,
the count check, the published cloud), `tracked` (contacts remembered from history),
`refining_engine` (Algorithm 2 with the refined output, what cdm_node runs).
"""
