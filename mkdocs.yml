site_name: rosa
site_description: >-
  ROSA, harnessing robot states for vision-language and action alignment: collect, train, evaluate and deploy
  LLaVA-style VLAs on a MuJoCo Franka benchmark
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.highlight

# Links from docs/ to other files of the repository (committed results, CONTRIBUTING.md) are copied into
# the site under repo/; see the hook's docstring.
hooks:
  - docs/_hooks/repo_links.py
exclude_docs: |
  _hooks/

validation:
  links:
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/_hooks/griffe_rst.py:RstRoles
            # The docstrings are reStructuredText-flavoured prose without Args/Returns sections; the
            # google parser reads them as plain Markdown and warns on nothing.
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_if_no_docstring: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Install: install.md
  - Quickstart: quickstart.md
  - The benchmark: benchmark.md
  - Data: data.md
  - Training: training.md
  - Evaluation: evaluation.md
  - Deployment: deployment.md
  - Experiments: experiments.md
  - API reference:
      - rosa.core: api/core.md
      - rosa.tokenizer: api/tokenizer.md
      - rosa.policy: api/policy.md
      - rosa.evaluate: api/evaluate.md
      - rosa.data: api/data.md
      - rosa.train: api/train.md
      - rosa.serve.client: api/serve-client.md
      - rosa.sim.envs: api/sim-envs.md
  - Troubleshooting: troubleshooting.md
  - Contributing: repo/CONTRIBUTING.md
  - Research notes:
      - research/README.md
      - research/2026-12-15-paper-tables-default-scale.md
      - research/2026-12-15-tiny-vlm-pretraining.md
      - research/2026-12-15-what-limits-the-tiny-default.md
      - research/2026-12-17-demo-at-60-demos.md
      - research/2026-12-17-fold-gripper-and-augmentation.md
      - research/2026-12-17-soft-bin-targets.md
      - research/2026-12-18-near-object-vlm.md
      - research/2026-12-18-vlm-pretraining-scenes.md
      - research/2026-12-19-demo-100-demos-frozen-tower.md
      - research/2026-12-19-grasp-yaw.md
      - research/2026-12-19-model-comparison.md
      - research/2026-12-20-demo-default.md
      - research/2026-12-20-policy-precision.md
      - research/2026-12-20-training-and-startup-speed.md
      - research/2026-12-21-mechanism.md
      - research/2026-12-21-state-task.md
      - research/2026-12-21-tables-new-recipe.md
      - research/2026-12-22-vlm-knowledge-and-remaining-tables.md
      - research/2026-12-22-one-shot-and-100-demos.md
      - research/2026-12-23-offline-error-and-bookkeeping.md
      - research/2026-12-24-confirmatory-protocol.md
      - research/2026-12-24-confirmatory-pilot.md
