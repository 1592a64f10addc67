site_name: rosa
site_description: >-
  ROSA, harnessing robot states for vision-language and action alignment: collect, train, evaluate and deploy
  LLaVA-style VLAs on a MuJoCo Franka benchmark
# No public address is published yet: a placeholder on GitHub Pages, to be replaced by the real one. Without a
# site_url, 404.html links to / (broken wherever the site is not at a domain's root) and sitemap.xml is empty.
site_url: https://rosa-vla.github.io/rosa/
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

# A wider content column and wrapping code blocks (the commands run to 150 characters).
extra_css:
  - stylesheets/extra.css

# Links from docs/ to other files of the repository (committed results, CONTRIBUTING.md) are copied into
# the site under repo/; see the hook's docstring.
hooks:
  - docs/_hooks/repo_links.py
# research/README.md is the notes' index as GitHub shows the folder; the site's is research/index.md (mkdocs
# would drop the README for it with a warning, which --strict makes an error).
exclude_docs: |
  _hooks/
  research/README.md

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
  # No pymdownx.inlinehilite: it stashes every inline code span, and mkdocstrings copies the headings of a
  # docstring, stash placeholders and all, into the page's table of contents, where they resolve against the page's
  # stash instead: "Mixing (see `rosa.train.data`)" showed as "Mixing (see )", or as another block's text.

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

# Short on purpose: the research notes are listed, dated, on research/index.md and not one by one here.
nav:
  - Home: index.md
  - Getting started:
      - Install: install.md
      - Quickstart: quickstart.md
      - Troubleshooting: troubleshooting.md
  - Guide:
      - The benchmark: benchmark.md
      - Data: data.md
      - Training: training.md
      - VLM families: families.md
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
  - Research notes: research/index.md
  - Contributing: repo/CONTRIBUTING.md
