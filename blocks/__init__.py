"""Function blocks of softdcs: pure numerics, numpy and the standard library only.

Every block follows one shape (see :mod:`blocks.base`): parameters fixed at construction, an explicit
state value, and one ``step(state, inputs) -> (outputs, new_state)`` per scan. Blocks never read a
clock, never log and never raise on bad process data: they return a status.
"""
