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
hooks:
  - scripts/mkdocs_results.py  # the committed reports in artifacts/ as results/ pages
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
      - LeRobot datasets: lerobot.md
  - JCAC: jcac.md
  - Collection: collection.md
  - Serving a policy: serving.md
  - Reliability: reliability.md
  - Reproducing the results: reproduce.md
  - Evaluation: evaluation.md
  - Studies:
      - Stress (§5.3): studies/stress.md
      - Closed-loop coverage: studies/closed_loop.md
      - On-policy JCAC: studies/on_policy.md
      - LIBERO-safety: studies/libero_safety.md
      - D1-T deployment (§5.5): studies/d1t.md
  - Performance: performance.md
  - Known limits: limits.md
  - Tests that guard the architecture: tests.md
  - Results (committed reports):
      - MT10 JCAC, Table 2: results/jcac_mt10_v3_mw312/calibration_report.md
      - MT10 JCAC head design: results/jcac_mt10_v3_mw312/head_design.md
      - Stress study: results/stress_mt10_v3_mw312/stress_report.md
      - Stress study, expert displacement: results/expert_displacement/expert_displacement.md
      - Clean ranking: results/ranking_mt10_v3_mw312/stress_report.md
      - Closed-loop coverage: results/closed_loop_mt10_v3_mw312/closed_loop_report.md
      - On-policy JCAC: results/on_policy_mt10_mw312/on_policy_report.md
      - LIBERO-safety study: results/libero_safety_rebuilt/libero_safety_report.md
      - LIBERO-safety study (TinyVLA): results/libero_safety_tinyvla_rebuilt/libero_safety_report.md
      - D1-T deployment (v2 policy): results/d1t_deployment_v2_rebuilt/d1t_report.md
      - Ablation (small): results/ablation_small/ablation_report.md
      - The demo's report: results/demo/report.md
      - MT50 expert evaluation: results/mt50_expert/eval.md
      - MT50 small policy (4 tasks): results/mt50_small_policy_4tasks/eval.md
      - MT50 small policy (quick): results/mt50_small_policy_quick/eval.md
      - MT10 reference v2 evaluation: results/reference_policy_v2/eval/eval.md
      - MT10 reference v2 under brightness: results/reference_policy_v2/brightness/summary.md
      - LIBERO policy JCAC: results/libero_policy/jcac_rebuilt/calibration_report.md
      - LIBERO-safety DAgger rounds: results/libero_policy_v2/dagger.md
      - LIBERO policy JCAC head design: results/libero_policy/jcac_rebuilt/head_design.md
      - LIBERO TinyVLA JCAC: results/libero_tinyvla/jcac_rebuilt/calibration_report.md
      - LIBERO TinyVLA JCAC head design: results/libero_tinyvla/jcac_rebuilt/head_design.md
      - D1-T v2 policy JCAC: results/d1t_policy_v2/jcac/calibration_report.md
      - D1-T v2 policy JCAC head design: results/d1t_policy_v2/jcac/head_design.md
      - MT10 reference v3, eval split: results/reference_policy_v3/eval/eval.md
      - MT10 reference v3 under brightness: results/reference_policy_v3/brightness/summary.md
      - Expert demonstrations 5x10: expert_demos_5x10.md
  - API reference:
      - reference/index.md
      - Policies: reference/policies.md
      - JCAC: reference/jcac.md
      - Environments: reference/envs.md
      - Collectors and data: reference/collectors.md
      - Studies: reference/studies.md
