# The documentation site: the pages in docs/ and an API reference generated from the docstrings.
# Build it with `make docs` (strict: any warning fails the build; tests/test_docs_build.py checks
# the same in CI). The site lands in site/.
site_name: torchgpvi
site_description: Online value iteration with Gaussian processes (Rottmann & Burgard, ICRA 2009) in PyTorch/GPyTorch
docs_dir: docs
site_dir: site
strict: true

theme:
  name: readthedocs
  navigation_depth: 3

exclude_docs: |
  data/
  reference/_*.py


nav:
  - Home: index.md
  - The method: algorithm.md
  - The GP layer: gp.md
  - Architecture: architecture.md
  - Public API: api.md
  - Experiments: experiments.md
  - History of the experiments: history.md
  - Gymnasium: gym.md
  - TensorBoard: tensorboard.md
  - Performance: performance.md
  - API reference:
      - Overview: reference/index.md
      - torchgpvi.agent: reference/agent.md
      - torchgpvi.value_guard: reference/value_guard.md
      - torchgpvi.hyperparameters: reference/hyperparameters.md
      - torchgpvi.config: reference/config.md
      - torchgpvi.presets: reference/presets.md
      - torchgpvi.rewards: reference/rewards.md
      - torchgpvi.learned_reward: reference/learned_reward.md
      - torchgpvi.value_iteration: reference/value_iteration.md
      - torchgpvi.gp: reference/gp.md
      - torchgpvi.rollout: reference/rollout.md
      - torchgpvi.realtime: reference/realtime.md
      - torchgpvi.training: reference/training.md
      - torchgpvi.evaluation: reference/evaluation.md
      - torchgpvi.statistics: reference/statistics.md
      - torchgpvi.provenance: reference/provenance.md
      - torchgpvi.plots: reference/plots.md
      - torchgpvi.experiments: reference/experiments.md
      - torchgpvi.sb3: reference/sb3.md
      - torchgpvi.wrappers: reference/wrappers.md
      - torchgpvi.envs: reference/envs.md
      - torchgpvi.baselines: reference/baselines.md
      - torchgpvi.learning: reference/learning.md
      - torchgpvi.change_detection: reference/change_detection.md
      - torchgpvi.checkpoint: reference/checkpoint.md
      - torchgpvi.logging: reference/logging.md
      - torchgpvi.settings: reference/settings.md
      - torchgpvi.errors: reference/errors.md
      - torchgpvi.utils: reference/utils.md
      - torchgpvi.testing: reference/testing.md

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/reference/_griffe_torchgpvi.py:TorchgpviDocstrings
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            heading_level: 1
