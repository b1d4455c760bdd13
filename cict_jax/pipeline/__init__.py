"""The trained model in inference: the home of everything that runs a trained CICT.

    from cict_jax import pipeline
    config, params, step = pipeline.load_cict_checkpoint(workdir)
    plan = jax.jit(pipeline.make_plan_fn(config))
    out = plan(params, camera, route, obstacles, None, v0, times)

* :mod:`cict_jax.pipeline.models`: the network factories (G, D) and :class:`CICTParams`.
* :mod:`cict_jax.pipeline.predict`: the IPM grid of the camera, host batches -> device arrays,
  batched prediction and the intention IoU.
* :mod:`cict_jax.pipeline.planner`: one sensor frame -> trajectory, with input checks and the
  streaming feature cache.
* :mod:`cict_jax.pipeline.checkpoint`: loading a trained model (config + weights) for
  inference.

Training (``cict_jax.train``) and evaluation (``cict_jax.evaluate``) build on this package; it
imports neither (``docs/architecture.md``).
"""

from cict_jax.pipeline.checkpoint import (
    CICT_MODEL_KIND,
    TRAJECTORY_MODEL_KIND,
    check_model_kind,
    checkpoint_kind,
    load_checkpoint,
    load_cict_checkpoint,
    load_trajectory_checkpoint,
)
from cict_jax.pipeline.models import (
    CICTParams,
    discriminator_model,
    generator_model,
    inference_params,
    init_discriminator_params,
    init_generator_params,
)
from cict_jax.pipeline.planner import (
    DEFAULT_QUERY_TIMES,
    PlannerInputError,
    make_batched_plan_fn,
    make_plan_fn,
    plan_from_sensors,
)
from cict_jax.pipeline.predict import (
    batch_from_host,
    camera_ipm_grid,
    images_from_host,
    intention_iou,
    make_cict_predict,
    obstacles_from_maps,
)

__all__ = [
    "CICT_MODEL_KIND",
    "DEFAULT_QUERY_TIMES",
    "TRAJECTORY_MODEL_KIND",
    "CICTParams",
    "PlannerInputError",
    "batch_from_host",
    "camera_ipm_grid",
    "check_model_kind",
    "checkpoint_kind",
    "discriminator_model",
    "generator_model",
    "images_from_host",
    "inference_params",
    "init_discriminator_params",
    "init_generator_params",
    "intention_iou",
    "load_checkpoint",
    "load_cict_checkpoint",
    "load_trajectory_checkpoint",
    "make_batched_plan_fn",
    "make_cict_predict",
    "make_plan_fn",
    "obstacles_from_maps",
    "plan_from_sensors",
]
