"""Pure-numpy physics of the sphere-plate impact and its sound radiation.

Sign convention, shared by every module here and by the FMUs built over them:
the z axis points up, out of the plate, into the half space that holds the sphere
and the receivers. Forces applied to the plate (contact, active) and the plate's
deflection w are positive *downward* (-z), the direction of the impact, so that a
positive static force gives a positive deflection. The sphere's position is the
downward displacement of its lowest point from the undeformed plate surface
(negative while it is above the plate); its velocity is positive downward.
Everything is in SI units.
"""
