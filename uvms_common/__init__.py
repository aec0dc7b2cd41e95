"""uvms_common: the pure code of uvms.

Maths (kinematics, control laws, allocation, estimation, metrics), message
schemas, parameter declarations, clocks and the app anatomy.  Nothing in this
package imports zenoh: every piece can be tested without a bus.
"""
