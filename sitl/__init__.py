"""The bundled software-in-the-loop vehicle: the paper's full hybrid dynamics behind MAVLink."""
