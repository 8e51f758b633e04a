"""Emulated devices, written from their own specifications (never from the controller code
that decodes them): the motor encoders."""
