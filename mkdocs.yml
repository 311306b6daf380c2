# The documentation site: `make docs` builds it into site/ (strict: any warning fails the build).
site_name: ovaug
site_description: Speech-dependent own-voice data augmentation for hearables
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Your own recordings: own-data.md
  - Commands and configuration: commands.md
  - The embedded toy corpus: toy-corpus.md
  - Stages and choices: stages.md
  - Model file: model-file.md
  - Shards: shards.md
  - Determinism, resume, failures, scale: determinism.md
  - Training and the comparison: training.md
  - Measured: measured.md
  - Code layout: code-layout.md
  - Data and licences: data.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
