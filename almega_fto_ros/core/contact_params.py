"""Parameters of a contact anywhere on the arm, as rows of
:class:`~almega_fto_ros.core.params.ParamSpec` (plain tables: the schema imports them without
the numerics): where the simulator's contact body hits (``contact.frame``, ``contact.offset``)
and ``fto_observer``'s localization of a contact (``localization.*``). All structural
(read-only)."""

#: almega_sim's contact point (core/sim/contact.py): (name, default, description).
CONTACT_POINT_PARAMS = (
    ('contact.frame', '', "The link the contact point is in ('' : tool_frame)"),
    ('contact.offset', [0.0, 0.0, 0.0], "The contact point in contact.frame's coordinates [m] "
     "(zero: the frame's origin; any point of a link's surface)"),
)
#: fto_observer's localization (core/estimation/localization.py): (name, default,
#: description with units, minimum or None).
LOCALIZATION_PARAMS = (
    ('localization.enabled', True, 'Localize the contact while one is flagged: '
     '~/contact_point, ~/contact_force, ~/contact_markers (core/estimation/localization.py; '
     'off by itself without collision geometry)', None),
    ('localization.rate_hz', 50.0, 'Most localizations per second while a contact is flagged '
     '[Hz]', 0.1),
    ('localization.spacing', 0.01, 'Sampling of the collision surfaces [m]', 0.002),
    ('localization.friction', 0.5, 'Friction coefficient of the cone the contact force lies '
     'in [-]', 0.0),
    ('localization.tolerance', 0.2, 'Residual margin of the point determination [N·m] (the '
     'estimate error with an identified model)', 0.0),
    ('localization.relative_tolerance', 0.0, "The margin's part relative to |tau_hat| [-]",
     0.0),
    ('localization.ambiguity_radius', 0.03, 'Largest spread of the points explaining the '
     'torque for a point to be reported [m]', 0.0),
)
