"""Controllers: OCP definitions (dq, baseline), the SQP-RTI solver, QP back ends."""
