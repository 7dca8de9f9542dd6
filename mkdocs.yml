site_name: trocar
site_description: Accurate, safe control of minimally invasive surgical instruments
docs_dir: docs
site_dir: .ci/build/site
strict: true
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Architecture: architecture.md
  - Conventions: conventions.md
  - References: references.md
  - Subsystems:
      - Flexion model: flexion-model.md
      - Flexion study: flexion-study.md
      - Virtual fixtures: fixtures.md
      - Stereo surface tracking: stereo.md
      - Tool tracking: tool-tracking.md
      - Image-guided system: image-guided.md
      - Image-guided vision: image-guided-vision.md
      - Sensorless homing: homing.md
      - Haptic interface: haptic.md
      - Simulation: simulation.md
      - OpenIGTLink: openigtlink.md
      - The live bench: live.md
      - Viewing runs (MCAP, Foxglove): viewing.md
      - Runner: runner.md
      - Checking a component: component-checks.md
  - API reference:
      - geometry: api/geometry.md
      - instruments: api/instruments.md
      - devices: api/devices.md
      - devices.haptic: api/devices.haptic.md
      - control: api/control.md
      - control.fixtures: api/control.fixtures.md
      - perception: api/perception.md
      - calibration: api/calibration.md
      - system: api/system.md
      - sim: api/sim.md
      - hardware: api/hardware.md
      - io: api/io.md
      - io.igtl: api/io.igtl.md
      - io.mcap: api/io.mcap.md
      - runner: api/runner.md
      - bench: api/bench.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_submodules: false
            filters: ["!^_"]
