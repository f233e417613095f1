"""Brake based on Coulomb friction (Modelica.Mechanics.Rotational.Components.Brake): the law of
FrictionClutch between a housing and a shaft.

Connect flange_a to the housing (a Fixed, or a carrier) and flange_b to the braked shaft: w_rel is
the shaft's speed relative to the housing.  (Modelica's Brake passes the shaft through flange_a
and flange_b and brakes it against a support; here the shaft is flange_b alone.)
"""
from .friction_clutch import FrictionClutch


class Brake(FrictionClutch):
    DOC = ("Coulomb friction brake (Modelica's Brake): FrictionClutch's law between the housing (flange_a) "
           "and the shaft (flange_b), normal force fn = fn_max*f_normalized (signal port).")
