"""The synthetic_driving dataset builder (see synthetic_driving_dataset_builder)."""
