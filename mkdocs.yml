# The documentation site: `pip install -e '.[docs]'` then `mkdocs build --strict` (CI: .ci/run)
# or `mkdocs serve`. Offline by design: no remote fonts, scripts or plugins that fetch.
site_name: geocbf
site_description: Geometric CLF-CBF quadratic-program controllers on R3, S2 and SO3
docs_dir: docs
exclude_docs: hooks.py     # the build hook below, not a page or an asset
site_dir: site
strict: true
use_directory_urls: false
theme:
  name: material
  font: false            # no Google Fonts: the site renders offline with the system fonts
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default
hooks:
  - docs/hooks.py        # renders the generated references (spec keys, verify report fields)
plugins:
  - search               # built-in, bundled lunr index; no network
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
extra_css:
  - stylesheets/extra.css  # local file: wider pages for the reference tables
markdown_extensions:
  - admonition
  - def_list             # the "term / :   definition" lists of math.md and the report page
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true
nav:
  - Home: index.md
  - Mathematics: math.md
  - Constraint shapes: shapes.md
  - Verification: verification.md
  - Certified feasibility: certify.md
  - HTML report and animations: report.md
  - "Verify: falsification, sampling inside C, chatter": verify-falsify.md
  - Product systems: products.md
  - "Composite bodies: SE3 in the registry": composite-bodies.md
  - Tutorials:
      - "Fig. 2: point mass between spheres": tutorials/fig2-point-mass.md
      - "Fig. 3: spherical pendulum in a cone band": tutorials/fig3-spherical-pendulum.md
      - "SO(3): rigid body with attitude cones": tutorials/so3-rigid-body-cones.md
      - "SO(3): 3D pendulum with gravity": tutorials/so3-3d-pendulum-gravity.md
      - "SO(3): spacecraft slew around the Sun": tutorials/spacecraft-sun-avoidance.md
      - "R3: drone crossing a room": tutorials/drone-room.md
      - "S2: pendulum and a rotating keep-out cone": tutorials/pendulum-rotating-keepout.md
  - Reference:
      - Spec file: reference/spec.md
      - Command line: reference/cli.md
      - Verify report: reference/verify-report.md
      - Compiled simulation loop: reference/compiled-loop.md
      - "Flags, warnings and input continuity": summary.md
      - Backends and performance: performance.md
  - Python API:
      - api/index.md
      - Spec models: api/spec.md
      - Controller and simulation: api/controller.md
      - Verification: api/verify.md
      - Manifolds and shapes: api/manifolds.md
