"""nao-home contracts: key expressions, typed messages, config and scenario formats, Zenoh helper.

Everything more than one service relies on lives here so that a key or a field is defined
exactly once. Nothing in this package except :mod:`shared.session` imports zenoh.
"""
