site_name: fabrivla-rl
site_description: TorchRL environments and rollout collectors for lightweight VLA policies with calibrated action uncertainty
docs_dir: docs
site_dir: site
strict: true
validation:
  anchors: warn
theme:
  name: material
  features: [navigation.sections, content.code.copy]
# docs/ still holds the committed artifacts next to their reports (until they move to their own
# folder): only pages and figures are part of the site.
exclude_docs: |
  *.safetensors
  *.json
  *.npz
  *.parquet
  *.txt
  *.mp4
  *.html
  tokenizer/
  run/
  heads/
  context_shift/
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Getting started:
      - Architecture: architecture.md
      - Environments: environments.md
      - The executor contract: executor.md
      - Expert demonstrations: demonstrations.md
  - Policy:
      - FabriVLA: policy.md
      - The retrained policies: policies_v2.md
      - Adding a policy: adding_a_policy.md
      - Committed artifacts: artifacts.md
  - How-to:
      - Adding a suite: adding_a_suite.md
      - Adding a perturbation: adding_a_perturbation.md
  - JCAC: jcac.md
  - Collection: collection.md
  - Evaluation: evaluation.md
  - Studies:
      - Stress (§5.3): studies/stress.md
      - Closed-loop coverage: studies/closed_loop.md
      - LIBERO-safety: studies/libero_safety.md
      - D1-T deployment (§5.5): studies/d1t.md
  - Performance: performance.md
  - Known limits: limits.md
  - Tests that guard the architecture: tests.md
  - Results (committed reports):
      - MT10 JCAC, Table 2: jcac_mt10/calibration_report.md
      - MT10 JCAC head design: jcac_mt10/head_design.md
      - Stress study: stress_mt10/stress_report.md
      - Stress study, expert displacement: stress_mt10/expert_displacement.md
      - Clean ranking: ranking_mt10/stress_report.md
      - Closed-loop coverage: closed_loop_mt10/closed_loop_report.md
      - LIBERO-safety study: libero_safety/libero_safety_report.md
      - D1-T deployment: d1t_deployment/d1t_report.md
      - D1-T deployment (day): d1t_deployment_day/d1t_report.md
      - D1-T deployment (v2 policy): d1t_deployment_v2/d1t_report.md
      - Ablation (small): ablation_small/ablation_report.md
      - Calibration (small): calibration_small/calibration_report.md
      - The demo's report: demo/report.md
      - MT50 expert evaluation: mt50_expert/eval.md
      - MT50 small policy (4 tasks): mt50_small_policy_4tasks/eval.md
      - MT50 small policy (quick): mt50_small_policy_quick/eval.md
      - MT10 reference evaluation: reference_policy/eval/eval.md
      - MT10 reference v2 evaluation: reference_policy_v2/eval/eval.md
      - MT10 reference v2 under brightness: reference_policy_v2/brightness/summary.md
      - LIBERO policy JCAC: libero_policy/jcac/calibration_report.md
      - LIBERO-safety DAgger rounds: libero_policy_v2/dagger.md
      - LIBERO policy JCAC head design: libero_policy/jcac/head_design.md
      - D1-T policy JCAC: d1t_policy/jcac/calibration_report.md
      - D1-T policy JCAC head design: d1t_policy/jcac/head_design.md
      - D1-T v2 policy JCAC: d1t_policy_v2/jcac/calibration_report.md
      - D1-T v2 policy JCAC head design: d1t_policy_v2/jcac/head_design.md
      - Expert demonstrations 5x10: expert_demos_5x10.md
  - API reference:
      - reference/index.md
      - Policies: reference/policies.md
      - JCAC: reference/jcac.md
      - Environments: reference/envs.md
      - Collectors and data: reference/collectors.md
      - Studies: reference/studies.md
