# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (live preview)
# or `mkdocs build --strict` (the site in site/, every warning an error, as CI runs it).
site_name: occmatch
site_description: >-
  Distances between occupancy measures (Sinkhorn, Wasserstein, MMD) and Sinkhorn
  Imitation Learning trainers.
docs_dir: docs
site_dir: site

theme:
  name: material
  font: false  # the system fonts: the site loads nothing from elsewhere
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home and quick start: index.md
  - The metric and its protocol: metrics.md
  - Algorithms:
      - Sinkhorn Imitation Learning: sil.md
      - "Baselines: BC, GAIL and AIRL": baselines.md
      - Trainer, TRPO and experts: training.md
      - Score a policy of another library: score-a-policy.md
  - Sweeps and reproduction:
      - "Sweeps, reports and their cost": sweeps.md
      - The reduced reproduction: reproduction.md
  - Benchmarks: benchmarks.md
  - Results appendix: results.md
  - API reference:
      - api/index.md
      - occmatch:
          - Distances: api/distances.md
          - Solver: api/solver.md
          - Costs: api/costs.md
          - Evaluation protocol: api/protocol.md
          - Comparing learners: api/compare.md
          - Inputs and weights: api/inputs.md
          - Bounded memory: api/bounded.md
      - occmatch_train:
          - config: api/train/config.md
          - rewards: api/train/rewards.md
          - algos.sil: api/train/sil.md
          - evaluation: api/train/evaluation.md
          - rollout: api/train/rollout.md
          - policy_files: api/train/policy_files.md
          - trpo: api/train/trpo.md
          - methods: api/train/methods.md
          - run_state: api/train/run_state.md
          - sweep: api/train/sweep.md
          - sweep_report: api/train/sweep_report.md
          - run_summary: api/train/run_summary.md
          - diagnostics: api/train/diagnostics.md
          - provenance: api/train/provenance.md

# The committed run directories under results/ keep their small files (configurations,
# evaluations, logs as CSV, figures) on the site; policies, checkpoints, expert sets,
# JSON Lines logs, locks and TensorBoard logs stay in the repository only.
exclude_docs: |
  /griffe_rst.py
  __pycache__/
  *.pt
  *.npz
  *.jsonl
  *.lock
  tensorboard/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# The report pages of the committed sweep: linked from reproduction.md (which includes
# their tables), not listed in the navigation.
not_in_nav: |
  /reproduction/sweep/report/*.md
  /reproduction/fair/report/*.md
  /reproduction/fair/reevaluated/*.md
  /reproduction/reward-cross/report/*.md
  /reproduction/three-envs/report/*.md
  /reproduction/three-envs-all/report/*.md
  /results/*/README.md
  /results/*/results.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:  # reproduction.md includes the committed report's tables
      base_path: ["."]
      check_paths: true
  # Math: \( ... \) inline and \[ ... \] displayed (docs/griffe_rst.py writes the
  # docstrings' :math: roles and math directives so), marked up in arithmatex's generic
  # form (<span class="arithmatex">, <div class="arithmatex">) for a renderer served with
  # the site; "$" is left alone (the pages use it as a shell prompt and for money).
  # Neither mkdocs-material nor pymdown-extensions ships a renderer, and the build
  # fetches nothing: without one the formulas show as their TeX source.
  - pymdownx.arithmatex:
      generic: true
      inline_syntax: [round]
      block_syntax: [square, begin]

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_rst.py:RestToMarkdown  # the docstrings' reST markup as Markdown
            docstring_style: numpy
            docstring_section_style: table
            heading_level: 2
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
