# The documentation site: `mkdocs build --strict` (CI runs it, into the git-ignored site/).
# Nothing is fetched at build time: no web fonts, no external inventories, only the built-in search.
site_name: asqrl
site_description: "Robots that know what to ask: detect the reward features demonstrations left underspecified, ask about them, learn the reward"
docs_dir: docs
site_dir: site
use_directory_urls: false  # the built pages open from the file system as well

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - tables
  - attr_list
  - admonition
  - toc:
      permalink: true

hooks:
  - tools/mkdocs_doctests.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

not_in_nav: |
  /screenshots/study-used-for-the-screenshots.toml

nav:
  - Home: index.md
  - Guides:
      - Reproduce the paper: reproduce.md
      - Your own robot and recordings: recordings.md
      - "A worked example: a KUKA iiwa": own-robot.md
      - Run a study with people: study.md
      - Serving behind nginx: deploy/README.md
      - The study under a crowd: crowd.md
      - Analyse a study, and its power: analysis.md
  - Commands: commands.md
  - Results: results.md
  - How it works:
      - The method and the modules: how-it-works.md
      - Detection with correlated features: detectors.md
  - Using the library: library.md
  - API reference:
      - Detection: api/detection.md
      - Learning and episodes: api/learning.md
      - Relevance: api/relevance.md
      - Robots, recordings, rollouts: api/robots.md
      - Environments: api/envs.md
      - Experiments: api/experiments.md
      - Statistics: api/stats.md
      - The user study: api/study.md
  - Development: development.md
