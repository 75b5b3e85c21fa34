"""A tiny valid CMU ASF skeleton (femur + tibia) and a two-frame AMC take for it: the seeds of the ASF/AMC
parsing tests (test_asf_amc.py: malformed-file line numbers refer to these texts) and of the reader fuzzing
(test_reader_fuzz.py)."""

TINY_ASF = """# tiny
:version 1.10
:name VICON
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name femur
     direction 0.34202 -0.939693 0
     length 7.5
     axis 0 0 20  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name tibia
     direction 0.34202 -0.939693 0
     length 7.3
     axis 0 0 20   XYZ
    dof rx
  end
:hierarchy
  begin
    root femur
    femur tibia
  end
"""

TINY_AMC = """#!OML:ASF tiny.asf
:FULLY-SPECIFIED
:DEGREES
5
root 1 17 2 -4 -68 12
femur -14 -1 21
tibia 33
6
root 1 17 2 -4 -68 12
femur -14 -1 21
tibia 34
"""
