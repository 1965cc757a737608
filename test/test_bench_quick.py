"""
Smoke-test the benchmark scripts in their ``--quick`` mode (CI): they run and print a table.

No timing is asserted: the figures depend on the machine and its load.  Each script writes
its section into a temporary Markdown file (never docs/BENCHMARKS.md).
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(script, tmp_path, *extra, timeout=600):
    output = tmp_path / 'BENCHMARKS.md'
    env = dict(os.environ)
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    env['XDG_CACHE_HOME'] = str(tmp_path / 'xdg')
    result = subprocess.run([sys.executable, str(ROOT / 'bench' / script), '--quick',
                             '--output', str(output), *extra], capture_output=True, text=True,
                            env=env, timeout=timeout, cwd=str(tmp_path))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout, output


def _check_table(stdout, output, section):
    assert '| workload' in stdout and '| ours' in stdout
    text = output.read_text()
    assert f'<!-- bench:{section} begin -->' in text and f'<!-- bench:{section} end -->' in text
    assert 'Machine:' in text and 'Reproduce: `python bench/' in text


def test_bench_evaluate_quick(tmp_path):
    pytest.importorskip('pinocchio')
    stdout, output = _run('bench_evaluate.py', tmp_path, '--systems', 'case51')
    _check_table(stdout, output, 'evaluate')
    assert 'batch of' in stdout


def test_bench_derive_quick(tmp_path):
    stdout, output = _run('bench_derive.py', tmp_path, '--systems', 'case51')
    _check_table(stdout, output, 'derive')
    assert 'cold start' in stdout and 'warm start' in stdout


@pytest.mark.integration
def test_bench_node_latency_quick(tmp_path, installed_prefix):
    stdout, output = _run('bench_node_latency.py', tmp_path, '--duration', '2')
    _check_table(stdout, output, 'node')
    assert 'relay' in stdout


def test_bench_refusal_quick(tmp_path):
    stdout, output = _run('bench_refusal.py', tmp_path)
    _check_table(stdout, output, 'refusal')
    assert 'alias bomb' in stdout and 'exponent bombs' in stdout


@pytest.mark.integration
def test_bench_demo_quick(tmp_path, installed_prefix):
    stdout, output = _run('bench_demo.py', tmp_path, '--duration', '1')
    _check_table(stdout, output, 'demo')
    assert 'free-running' in stdout


def test_bench_scale_quick(tmp_path):
    """The scale benchmark builds (child, niced, time limit), checks and times case 5.1."""
    pytest.importorskip('pinocchio')
    stdout, output = _run('bench_scale.py', tmp_path, '--systems', 'case51', '--timeout',
                          '300', '--routes')           # no other route: keep it cheap
    assert '| system' in stdout and '| case 5.1' in stdout and 'Targets (issue 15)' in stdout
    text = output.read_text()
    assert '<!-- bench:scale begin -->' in text and '<!-- bench:scale end -->' in text
    # the exact command of this run (bench_scale builds niced, and --routes with no route)
    assert ('Reproduce: `nice -n 10 python -m bench.bench_scale --systems case51 --routes '
            '--quick`') in text


def test_scale_systems_have_the_sizes_of_the_issue():
    """Every system of issue 15's table is built from example-robot-data with its N."""
    sys.path.insert(0, str(ROOT))
    from bench import scale_systems
    from serialdyn_ros.core.description import DescriptionError

    expected = {'case51': 6, 'mobile_ur5': 9, 'panda': 7, 'base_panda': 10, 'ur10_ur5': 12,
                'ur10_ur10': 12, 'ur10_panda': 13, 'panda_panda': 14, 'base_ur10_ur5': 15,
                'ur10_ur5_ur5': 18}
    assert list(expected) == list(scale_systems.SYSTEMS)
    for name, size in expected.items():
        try:
            system = scale_systems.load(name)
        except DescriptionError as error:
            if 'example-robot-data' in str(error):
                pytest.skip(str(error))
            raise
        assert len(system.coordinate_names) == size, name
    # The split Panda is the whole Panda: its masses add up to the URDF's chain.
    split = scale_systems.load('panda')
    whole = scale_systems.load('base_panda').small_arm
    masses = [float(j.link.mass) for arm in (split.large_arm, split.small_arm)
              for j in arm.joints]
    assert sum(masses) == pytest.approx(sum(float(j.link.mass) for j in whole.joints))
