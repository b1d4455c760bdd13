"""Table III of the paper, the ablation study of CI+CT (``cict experiment table3``; runner:
:mod:`experiments.comparative`).

    cict experiment table3 --budget quick --out runs/table3 [--dataset NAME/CONFIG]
        [--models ...] [--seeds N]

Rows (``cict train-trajectory --set`` switches on the defaults, which are CI+CT):

* CI+CT: the model as trained everywhere else (lambda_1 = 0.2, lambda_2 = 0.05).
* w/o intention: the potential maps with their intention layer removed (every value above
  free space becomes free space: ``model.intention_layer=False``), obstacles only.
* w/o v0: the condition without the current speed (``model.use_v0=False``).
* w/o cos: the basis layer's cosine replaced by a ReLU (``model.activation=relu``).
* w/o HOS: position loss only (lambda_1 = lambda_2 = 0).
* big HOS: lambda_1 = 1.0, lambda_2 = 0.5.
* constant velocity, constant acceleration, CTRV, CTRA and CI+DWA as in Table I.
"""

from __future__ import annotations

MODELS = {
    "CI+CT": {},
    "w/o intention": {"model.intention_layer": False},
    "w/o v0": {"model.use_v0": False},
    "w/o cos": {"model.activation": "relu"},
    "w/o HOS": {"loss.lambda_velocity": 0.0, "loss.lambda_acceleration": 0.0},
    "big HOS": {"loss.lambda_velocity": 1.0, "loss.lambda_acceleration": 0.5},
}
