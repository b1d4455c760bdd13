site_name: cict_jax
site_description: >-
  JAX/Flax implementation of CICT: imitation learning of a hierarchical driving model, from
  continuous intention to continuous trajectory.
docs_dir: docs
# `mkdocs build --strict` (what tests/test_docs.py runs) fails on every warning below.
strict: true
exclude_docs: |
  /hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/cict_pages.py

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      # The notebooks are stored executed (tests/test_notebook.py executes them again).
      execute: false
      cache: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members_order: source
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
            heading_level: 2
            docstring_options:
              # The docstrings document related arguments together ("a, b: ...") and give
              # types in the signature only.
              warn_unknown_params: false
              warn_missing_types: false

nav:
  - Start here: index.md
  - Concepts:
      - concepts.md
      - Conventions: conventions.md
      - Code architecture: architecture.md
      - The controller: controller.md
      - Closed-loop driving: closed_loop.md
  - Guides:
      - Training: guides/training.md
      - Evaluation: guides/evaluation.md
  - Notebooks:
      - Quickstart: notebooks/quickstart.ipynb
      - Batch trajectory queries: notebooks/trajectory_queries.ipynb
  - Commands: cli/
  - Datasets: datasets/
  - Performance: performance.md
  - API reference: api/
