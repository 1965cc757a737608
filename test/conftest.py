"""
Shared pytest set-up for the serialdyn_ros tests.

At import time, before any test module can import rclpy, the ROS environment is isolated:
discovery stays on this host, every test session gets its own ``ROS_DOMAIN_ID`` (in
1..100, claimed with an exclusive lock on ``/tmp/serialdyn-ros-domain-<id>.lock`` held for the
session, so that concurrent sessions on one machine never share a domain), ROS logs go to a fresh temporary directory and log output is not
buffered (the log directory is removed at exit unless ``SERIALDYN_KEEP_ROS_LOG`` is set).
``ROS_LOCALHOST_ONLY`` (deprecated since Jazzy) is removed so that it cannot
clash with ``ROS_AUTOMATIC_DISCOVERY_RANGE``.
"""

import atexit
import fcntl
import os
from pathlib import Path
import shutil
import tempfile

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def _claim_domain_id() -> int:
    """Return a ROS domain id no other live test session holds (lock kept until exit)."""
    first = os.getpid() % 100
    for offset in range(100):
        domain = 1 + (first + offset) % 100
        handle = open(os.path.join(tempfile.gettempdir(),
                                   f'serialdyn-ros-domain-{domain}.lock'), 'a')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _DOMAIN_LOCKS.append(handle)
        return domain
    raise RuntimeError('all ROS domain ids 1..100 are held by other test sessions')


_DOMAIN_LOCKS = []
if 'SERIALDYN_TEST_DOMAIN_CLAIMED' not in os.environ:
    os.environ['ROS_DOMAIN_ID'] = str(_claim_domain_id())
    os.environ['SERIALDYN_TEST_DOMAIN_CLAIMED'] = '1'
os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='serialdyn-ros-log-')
if not os.environ.get('SERIALDYN_KEEP_ROS_LOG'):
    atexit.register(shutil.rmtree, os.environ['ROS_LOG_DIR'], ignore_errors=True)
os.environ['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
os.environ.pop('ROS_LOCALHOST_ONLY', None)

PACKAGE = 'serialdyn_ros'
REPO_ROOT = Path(__file__).resolve().parent.parent
MARKER = Path('share', 'ament_index', 'resource_index', 'packages', PACKAGE)

_outcomes = {'passed': 0, 'failed': 0}


def pytest_configure(config):
    """Register the markers used by this suite."""
    config.addinivalue_line(
        'markers',
        'integration: starts ROS 2 nodes or processes from the installed package '
        '(slower; needs scripts/setup)')


def pytest_report_header(config):
    """Show the isolated ROS environment in the pytest header."""
    return (
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
        f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']} "
        f"ROS_LOG_DIR={os.environ['ROS_LOG_DIR']}")


def pytest_runtest_logreport(report):
    """Count the tests that actually ran (passed or failed, in any phase)."""
    if report.failed:
        _outcomes['failed'] += 1
    elif report.passed and report.when == 'call':
        _outcomes['passed'] += 1


def pytest_sessionfinish(session, exitstatus):
    """
    Fail a run in which no test ran when ``SERIALDYN_REQUIRE_TESTS`` is set.

    scripts/test sets it, so that a run where everything was skipped or deselected exits
    with pytest's "no tests collected" status 5 instead of 0.
    """
    if not os.environ.get('SERIALDYN_REQUIRE_TESTS'):
        return
    if exitstatus == 0 and not any(_outcomes.values()):
        session.exitstatus = pytest.ExitCode.NO_TESTS_COLLECTED


def is_ci():
    """Return whether this runs under CI (``CI`` set to a true value)."""
    return os.environ.get('CI', '').strip().lower() not in ('', '0', 'false', 'no')


def find_installed_prefix():
    """
    Return the colcon install prefix of this package, or None if it is not built.

    The prefix is looked up first on ``AMENT_PREFIX_PATH`` (set by scripts/env.sh), then
    in this repository's ``install/`` directory.
    """
    candidates = [
        Path(entry) for entry in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
        if entry
    ]
    candidates.append(REPO_ROOT / 'install' / PACKAGE)
    for prefix in candidates:
        if (prefix / MARKER).is_file():
            return prefix.resolve()
    return None


@pytest.fixture(scope='session')
def installed_prefix():
    """
    Return the install prefix ``install/serialdyn_ros`` of the built package.

    Skips when the package is not built, except under CI (``CI=true``), where a missing
    build is an error.
    """
    prefix = find_installed_prefix()
    if prefix is None:
        reason = (
            f'{PACKAGE} is not built: no {MARKER} under AMENT_PREFIX_PATH or '
            f'{REPO_ROOT / "install" / PACKAGE}; run scripts/setup (or scripts/test)')
        if is_ci():
            pytest.fail(reason)
        pytest.skip(reason)
    return prefix


@pytest.fixture(scope='session')
def model_cache():
    """
    Return ``fill(cache_dir, *names)``, which puts the models of ``config/<name>.yaml`` there.

    Each model is built once per session (C backend, into the session template of
    ``ros_helpers.built``, which the core tests' ``numeric('case51')`` and
    ``numeric('case52')`` share) and its verified cache entry copied into ``cache_dir``
    (made private, 0700), so the modules that start nodes on a warm private cache do not
    compile the same model again; the node then loads it as a cache hit, which checks the
    entry's SHA-256 as always.
    """
    import ros_helpers

    def fill(cache_dir, *names):
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        os.chmod(cache_dir, 0o700)
        for name in names:
            key = ros_helpers.built(name).report.cache_key
            shutil.copytree(ros_helpers.template_cache() / key, cache_dir / key,
                            dirs_exist_ok=True)
        return cache_dir

    return fill
