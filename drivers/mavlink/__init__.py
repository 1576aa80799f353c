"""MAVLink vehicles (ArduPilot, PX4): the codec and frame conversions (`codec`), the ground
station's session (`session`), links (`transport`), the driver (`driver`, URI
`mavlink:LINK`), and an ArduCopter-like vehicle for SITL testing (`vehicle`, `sitl`)."""
