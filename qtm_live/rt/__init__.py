"""The QTM real-time protocol without I/O: packet codec, parameter XML, server conversation."""
