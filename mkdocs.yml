site_name: brakedist
site_description: Emergency-braking distance from a quarter second of windshield accelerometer data.
docs_dir: docs
strict: true
exclude_docs: |
  *.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Command line: cli.md
  - The order tracker: ordertrack.md
  - Evaluation: evaluation.md
  - Simulator: simulator.md
  - Real recordings: evidence.md
  - Deployment: deployment.md
  - Training: training.md
  - Distributed training: distributed.md
  - Safety and bad input: safety.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Estimator and data: api/index.md
      - Models: api/models.md
      - Deployment: api/deploy.md
      - Simulator: api/sim.md
  - Changelog: changelog.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            # types live in the signatures (annotations); a docstring need not repeat them
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
