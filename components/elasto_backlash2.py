"""Backlash in series to a linear spring and damper whose torque jumps at contact
(Modelica.Mechanics.Rotational.Components.ElastoBacklash2, its law): as ElastoBacklash
(components/elasto_backlash.py) but in contact

  tau = 0 if tau_c + tau_d <= 0 else tau_c + tau_d        beyond +b/2 (mirrored beyond -b/2)

so the damper's whole torque d w_rel acts from the instant of contact (a jump) while it still
never pulls.  Events, loss power and potential as for ElastoBacklash.
"""
import sympy as sp

from .elasto_backlash import ElastoBacklash


class ElastoBacklash2(ElastoBacklash):
    DOC = ("Backlash b in series with a spring c and damper d (Modelica's ElastoBacklash2): no torque in the gap; in "
           "contact tau_c + tau_d, jumping to d*w_rel at contact, never pulling; phi_diff = phi_rel - phi_rel0.")

    @staticmethod
    def contact_torque(tau_c, tau_d):
        return sp.Max(tau_c + tau_d, 0)

    def limit_events(self, tau_c_b, tau_c_a, tau_d) -> dict:
        return {}
