"""Joint-disturbance observers of the paper, one module each, behind one interface.

==================  ==============================  =====================  ===================
name                class                           equations              tau_hat_d
==================  ==============================  =====================  ===================
``gmo``             :class:`~.gmo.GMO`              (5)-(9)                r
``fto_full``        :class:`~.fto_full.FullFTO`     (13)-(17)              M(q) z3
``fto_reduced``     :class:`~.fto_reduced.ReducedFTO`  (18)-(20)           M(q) z2
``fto_momentum``    :class:`~.fto_momentum.MomentumFTO`  (24)-(27)         z2
==================  ==============================  =====================  ===================

``base`` holds the interface (:class:`~.base.Observer`: ``reset``, ``update``, ``state``,
``set_gains``) and the sample convention; ``implicit`` the signed power of eq. (16) and the
implicit solve (all joints in one call) used by the FTO discretizations. Each module's
docstring states its discretization scheme.
"""

from typing import Dict, Type

from ....errors import ParameterError
from ...dynamics.model import RobotModel
from .base import Observer
from .fto_full import FullFTO
from .fto_momentum import MomentumFTO
from .fto_reduced import ReducedFTO
from .gmo import GMO

#: Observer classes by their registry name.
OBSERVERS: Dict[str, Type[Observer]] = {
    GMO.name: GMO,
    FullFTO.name: FullFTO,
    ReducedFTO.name: ReducedFTO,
    MomentumFTO.name: MomentumFTO,
}


def make_observer(name: str, model: RobotModel, **gains) -> Observer:
    """Create an observer by registry name.

    Args:
        name: One of :data:`OBSERVERS` (``'gmo'``, ``'fto_full'``, ``'fto_reduced'``,
            ``'fto_momentum'``).
        model: Robot model the observer uses (give it its own :class:`RobotModel`).
        **gains: Tuning parameters (see the class's ``GAINS``); scalars broadcast per joint.

    Returns:
        A new, not yet reset observer: the compiled subclass of the registry's class where
        the kernel has one and is built (:mod:`almega_fto_ros.core.estimation.kernel`).

    Raises:
        ParameterError: If the name is unknown or a gain is invalid.
    """
    cls = OBSERVERS.get(name)
    if cls is None:
        raise ParameterError('observer', name, f'one of {sorted(OBSERVERS)}')
    from ..kernel import observer_class    # here: the kernel's classes derive from these
    return observer_class(name, cls)(model, **gains)


__all__ = ['FullFTO', 'GMO', 'make_observer', 'MomentumFTO', 'Observer', 'OBSERVERS',
           'ReducedFTO']
