site_name: sb3-adr
site_description: "Adversarial Density Weighted Regression (ADR) as a Stable-Baselines3 algorithm"
docs_dir: docs
theme:
  name: readthedocs
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 3
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Algorithm: algorithm.md
  - Data: datasets.md
  - Results (quick profile): results.md
  - "The reproduction: what the standard benchmark says": reproduction.md
  - Results (standard profile, in progress): standard/results.md
  - "Beyond the paper: the benchmark so far": beyond-the-paper.md
  - Results (beyond the paper, in progress): beyond/results.md
  - Results (budget question, in progress): budget/results.md
  - Results (OOD comparison, in progress): ood/results.md
  - "W against the return it never saw": weight-ranking.md
  - Performance: performance.md
  - Reliability: reliability.md
  - How the code is laid out: layout.md
  - API reference: api.md
