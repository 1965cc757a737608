"""
Tests of :mod:`serialdyn_ros.ros.model_builder`: limits, progress log, time limit.

The logger is a list; the model built is checked against the core's in-process one.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

import ros_helpers
from serialdyn_ros.core import build_worker
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import derive
from serialdyn_ros.ros import model_builder
from systems import random_rigid_text

pytestmark = pytest.mark.skipif('c' not in available_backends(),
                                reason='needs a working C compiler')


class Log:
    """Collect log lines by level."""

    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(('info', text))

    def warning(self, text):
        self.lines.append(('warning', text))

    def text(self):
        return '\n'.join(line for _, line in self.lines)


def _build(doc, **kwargs):
    options = dict(cache_dir='', logger=Log(), max_coordinates=24, timeout=0.0,
                   timeout_parameter='startup_timeout', what='start-up')
    options.update(kwargs)
    return model_builder.build_model_logged(doc, system_from_document(doc), **options), \
        options['logger']


def test_a_system_beyond_max_coordinates_is_refused_before_deriving():
    doc = yaml.safe_load(random_rigid_text(2, large_joints=3, small_joints=4))
    started = []
    with pytest.raises(model_builder.LimitError) as error:
        _build(doc, max_coordinates=6, on_start=started.append)
    assert 'max_coordinates = 6' in str(error.value)
    assert '7 coordinates' in str(error.value)
    assert not started
    (model, _), _ = _build(ros_helpers.document('mobile_manipulator'), cache_dir='',
                           max_coordinates=6)
    assert model.size == 6


def test_progress_is_logged_with_times_and_a_hit_is_one_line(tmp_path):
    doc = ros_helpers.document('mobile_manipulator')
    doc['parameters']['g0'] = 9.80           # a key of its own
    (model, _), log = _build(doc, cache_dir=str(tmp_path / 'cache'))
    text = log.text()
    for words in ('building', 'child process', 'deriving the equations...',
                  'deriving the equations: done in', 'generating C: done in',
                  'compiling: done in', 'built in', 'no time limit'):
        assert words in text, (words, text)
    reference = compile_model(derive(system_from_document(doc), 'direct'),
                             backend=[b for b in available_backends() if b != 'c'][0])
    q = np.random.default_rng(5).normal(size=model.size)
    assert_allclose(model.mass_matrix(q), reference.mass_matrix(q), rtol=1e-10, atol=1e-10)
    again, log = _build(doc, cache_dir=str(tmp_path / 'cache'))
    assert len(log.lines) == 1 and 'loaded from the model cache' in log.text()
    assert again.report.cache_status == 'hit'


def test_the_time_limit_names_its_parameter(tmp_path):
    doc = yaml.safe_load(random_rigid_text(7, large_joints=4, small_joints=5))
    with pytest.raises(build_worker.BuildTimeout) as error:
        _build(doc, cache_dir=str(tmp_path / 'cache'), timeout=1.0,
               timeout_parameter='reload_timeout', what='reload')
    assert 'reload_timeout' in str(error.value) and 'killed' in str(error.value)
