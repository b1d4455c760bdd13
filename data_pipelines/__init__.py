"""tensorflow-datasets builders of cict_jax (array_record files, read without TensorFlow).

Importing a builder module registers it with tfds; :mod:`data_pipelines.build` builds any of them
from Python (the tfds CLI needs TensorFlow).
"""
