# The documentation site: MkDocs with the Material theme over docs/ (`python -m mkdocs build --strict`, checked by make test).
site_name: tendon-compliance
site_description: Model-less active compliance for tendon-driven continuum robots, on the microcontroller
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Overview: index.md
  - Installation: installation.md
  - Using it:
      - The simulator: simulator.md
      - Collecting data: collecting.md
      - Training: training.md
      - Evaluation: evaluation.md
      - Experiments: experiments.md
      - Sweeps on Ray: cluster.md
      - Seeing the robot: viewing.md
  - Firmware:
      - Fixed point and the core: firmware.md
      - The application and SITL: application.md
      - The serial protocol: protocol.md
      - STM32 port and QEMU: stm32.md
      - Reliability and safety: reliability.md
  - A robot of your own:
      - Bringing up a real robot: hardware.md
      - The plant interface: plant.md
  - Project:
      - Benchmarks: benchmarks.md
      - Development: development.md
      - Changelog: changelog.md
