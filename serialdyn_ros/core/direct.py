r"""
Derive the coupled model directly, the whole system as one chain (the reference route).

The small arm's first joint is mounted through the large arm's tip transform, and the
single-chain derivation of :mod:`serialdyn_ros.core.arm` (:math:`M = \sum\int J^T J\,dm`,
eq. 10) runs over all links at once.  The composed route must agree with it exactly.

==================  ==========  ==============================================
Symbol              Shape       Meaning
==================  ==========  ==============================================
``M``, ``C``, ``K`` N x N       as in :mod:`serialdyn_ros.core.model`
``G``               N           gravity forces, in terms of ``gravity_x/y/z``
``B``               N x n_j     input matrix
==================  ==========  ==============================================
"""

from __future__ import annotations


from .arm import derive_arm, derive_chain
from .clamped_mass import tip_loads
from .description import System
from .kinematics import origin_transform
from .model import SystemModel


def derive_direct(system: System) -> SystemModel:
    """Derive the coupled model of ``system`` as one chain."""
    large, small = system.large_arm, system.small_arm
    nL = len(large.coordinate_names)
    loads = tip_loads(system)
    chain = derive_chain('direct', large.joints + small.joints, system.coordinate_names,
                         pre={len(large.joints): origin_transform(large.tip)},
                         tip=origin_transform(small.tip), tip_loads=loads)
    M = chain.M
    large_model = derive_arm(large, loads)
    blocks = {'M_L': large_model.M, 'M_LS': M[0:nL, 0:nL] - large_model.M,
              'M_cp': M[0:nL, nL:], 'M_S': M[nL:, nL:]}
    return SystemModel(
        system=system, method='direct', coordinates=chain.coordinates,
        actuated=chain.joint_coordinates, large_coordinates=large.coordinate_names,
        q=chain.q, qd=chain.qd, M=M, K=chain.K, G=chain.gravity_vector(), B=chain.B,
        gravity_potential=chain.gravity_potential(), blocks=blocks,
        constants=dict(chain.constants))
