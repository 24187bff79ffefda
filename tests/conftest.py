"""Suite-wide collection rules: stable test ids, and the ``slow`` marker."""

from __future__ import annotations

import re

import pytest

# pytest-xdist (the README's test command) requires every worker to collect the same test ids:
# an id holding an object's address (``ids=repr`` on objects without a repr) differs per process
_ADDRESS = re.compile(r" at 0x[0-9a-f]+")

# The ``slow`` set (pyproject.toml's markers; .ci/run's header says why). The rule: the test
# functions whose items cost 1.4 core-s or more on average and 2.5 core-s or more in all (xdist
# worker CPU plus subprocesses, measured per test on a whole-suite run of the 2-core CI
# machine), after the speed-ups of this round; about 105 items and a little over half of the
# suite's core time. They are whole CLI runs in fresh processes, long closed loops, regenerated
# reports of every example and campaign, the bulk fuzz batch and cross-checks against a second
# solver; the library calls they make are each also made by a faster test outside the set. The
# tested-versions job runs every test; the lowest-versions job runs the suite without these
# (`-m "not slow"`). Round 8 ran the CLI tests whose subject is a command's output in the test
# process (tests/cli_inproc.py) and batched the falsification search: the tests that fell far
# below the rule (0.02-1.2 core-s in all: test_falsify's two, the CLI usage errors of
# test_certify and test_product_cli, test_spec_shapes' check warning, test_certify's feasible
# certified cells) left the set, so the lowest job runs them again. Every name listed must be a
# test function of its module (checked when the module is collected), so a rename cannot
# silently drop a test from the set.
SLOW: dict[str, tuple[str, ...]] = {
    "tests/test_hardening_text.py": (
        "test_every_output_follows_the_umask",  # a fresh process per umask, 4 commands in each
        "test_simulate_and_sweep_with_mathtext_names",
        "test_sweep_csv_cells_are_not_formulas",
        "test_generated_modules_run_without_executing_spec_text",  # pytest in a subprocess
    ),
    "tests/test_strategies_shapes.py": (
        "test_testgen_covers_every_shape_with_names_only_as_data",
        "test_moving_shapes_are_sampled_where_they_are_at_t",
    ),
    "tests/test_report_model.py": (
        "test_every_example_report_validates",  # verifies every spec and campaign
        "test_cli_files_of_a_campaign_and_a_sweep_validate",
        "test_cli_subprocess_writes_a_valid_report",
    ),
    "tests/test_hardening_inputs.py": ("test_bad_input_in_a_real_process",),
    "tests/test_verify.py": (
        "test_campaign_verdicts_and_schema",  # every campaign, whole
        "test_margin_matches_highs_on_real_states",
        "test_report_identical_for_one_and_two_workers",
    ),
    "tests/test_product_examples.py": (
        "test_team_swap_8_pd_collides",
        "test_team_swap_8_clf_cbf_qp_keeps_every_pair_apart_and_arrives",
        "test_se3_docking_safety_filter_docks_safely",
        "test_se3_docking_pd_violates_the_constraints",
        "test_pendulum_and_mass_separation_of_the_bob",
    ),
    "tests/test_fuzz_specs.py": (
        "test_fixed_seed_batch",  # 1000 inputs; the hypothesis fuzz tests stay in both jobs
        "test_specs_from_the_json_schema",  # test_one_schema_section_... keeps from_schema
    ),
    "tests/test_qp_backends.py": ("test_backends_match_brute_force",),
    "tests/test_certify.py": (
        "test_planted_pocket_is_never_certified",
        "test_cli_out_writes_the_refinement_plot",
        "test_cli_certify_writes_the_block",
    ),
    "tests/test_scale.py": (
        "test_shards_of_another_spec_or_settings_are_not_reused",
        "test_sweep_cli_table_plot_and_exit_code",
        "test_report_independent_of_shard_size_and_processes",
        "test_local_dask_cluster_gives_the_identical_report",
        "test_interrupted_then_resumed_equals_uninterrupted",
    ),
    "tests/test_product_rows.py": (
        "test_a_product_of_one_body_equals_the_body",
        "test_simulate_keeps_every_so3_and_s2_part_on_its_manifold",
        "test_se3_body_frame_feed_forward_tracks_a_moving_reference",
    ),
    "tests/test_verify_shapes.py": (
        "test_pointing_keepout_small_torque_fails",
        "test_example_spec_reports_are_unchanged",
        "test_moving_report_identical_for_any_worker_count",
        "test_halfspace_empty_d_and_speed_rows",
    ),
    "tests/test_controller.py": ("test_backends_agree_on_real_states",),
    "tests/test_product_cli.py": ("test_simulate_a_product_spec_writes_the_run_folder",),
    "tests/test_hardening_loader.py": (
        "test_long_problem_lists_are_capped",
        "test_fifo_is_refused_without_blocking",
    ),
    "tests/test_verify_wording.py": (
        "test_matching_sweep_campaign_exits_0_with_progress_per_variant",
    ),
    "tests/test_margin_general.py": (
        "test_campaign_reports_unchanged_on_the_simplex",
        "test_twenty_constraints_verify",
    ),
    "tests/test_report_html.py": (
        "test_simulate_page_escapes_every_user_string",
        "test_sweep_page",
    ),
    "tests/test_hardening_outputs.py": (
        "test_stdout_on_a_full_disk_is_one_clean_error",
        "test_two_concurrent_simulate_runs_into_one_folder",
        "test_stdout_closed_early_exits_quietly",
    ),
    "tests/test_testing_plugin.py": ("test_plugin_profiles_and_a_user_defined_profile",),
    "tests/test_cli.py": ("test_simulate_several_controllers_go_to_subfolders",),
    "tests/test_product_plots.py": ("test_cli_simulate_of_an_se3_spec_writes_both_pngs",),
    "tests/test_hardening_verify.py": ("test_fifo_target_is_refused_without_blocking",),
}


def _module_path(item: pytest.Item) -> str:
    return item.nodeid.split("::", 1)[0]


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    unstable = [item.nodeid for item in items if _ADDRESS.search(item.nodeid)]
    if unstable:
        raise pytest.UsageError(
            f"{len(unstable)} test ids hold a memory address, so pytest-xdist workers would "
            f"collect different tests (first: {unstable[0]}); give the parametrisation ids="
        )
    checked: set[str] = set()
    for item in items:
        path = _module_path(item)
        names = SLOW.get(path, ())
        if path in SLOW and path not in checked and isinstance(item, pytest.Function):
            checked.add(path)
            missing = [n for n in names if not callable(getattr(item.module, n, None))]
            if missing:
                raise pytest.UsageError(
                    f"tests/conftest.py SLOW lists {missing[0]!r} for {path}, which has no such "
                    "test function; rename or remove the entry"
                )
        if isinstance(item, pytest.Function) and item.originalname in names:
            item.add_marker(pytest.mark.slow)
