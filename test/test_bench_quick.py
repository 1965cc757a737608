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
