"""Early intention estimation (Kojima & Miura): which cup is the user reaching for?

- ``intent.ien``: the Intention Estimation Network (``IEN``, ``IENConfig``), its inputs
  (``hand_inputs``, ``scene_inputs``) and ``cup_probabilities``.
- ``intent.data``: trial files -> validated trials -> 10-frame sliding windows.
- ``intent.streaming``: ``StreamingEstimator`` (``reset(scene)``, ``step(frame) -> heatmap``).
- ``intent.estimators``: the pluggable estimator protocol the scenario drives, and the built-ins.
- ``python -m intent.train`` / ``python -m intent.evaluate``: training and the paper's Table 1.
- ``intent.affordance_net``: the AffordanceNet-style affordance extractor (issue 5).

Submodules are imported on demand so that ``import intent`` stays light.
"""
