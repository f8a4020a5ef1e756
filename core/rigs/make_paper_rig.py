#!/usr/bin/env python3
"""Generates core/rigs/paper.json, the built-in `paper` rig (see core/rigs/README.md).

Usage: python3 core/rigs/make_paper_rig.py 1150 core/rigs/paper.json
(the first argument is the focal length in pixels; without it the script prints the
largest focal length for which the object, 100 mm x 110 mm with heights within +-8 mm,
stays inside the middle 92 % of every 612 x 512 image). Plain Python 3, no packages.
The JSON file is the source of truth; this script records how it was made.
"""
import math, json, sys
def sph(polar_deg, az_deg, dist, back=False):
    p, a = math.radians(polar_deg), math.radians(az_deg)
    z = math.cos(p) * (-1 if back else 1)
    return [dist*math.sin(p)*math.cos(a), dist*math.sin(p)*math.sin(a), dist*z]
def norm(v):
    l = math.sqrt(sum(x*x for x in v)); return [x/l for x in v]
def dot(a,b): return sum(x*y for x,y in zip(a,b))
def cross(a,b): return [a[1]*b[2]-a[2]*b[1], a[2]*b[0]-a[0]*b[2], a[0]*b[1]-a[1]*b[0]]
def lookat(c, xhint):
    z = norm([-x for x in c])
    x = norm([xh - dot(xhint,z)*zz for xh,zz in zip(xhint,z)])
    y = cross(z,x)
    t = [-dot(x,c), -dot(y,c), -dot(z,c)]
    return [x+[t[0]], y+[t[1]], z+[t[2]], [0.0, 0.0, 0.0, 1.0]]
cams = [
 ("front0","front", sph(15,180,300), [1,0,0]),
 ("front1","front", sph(15,0,300), [1,0,0]),
 ("front2","front", sph(35,-90,300), [1,0,0]),
 ("back0","back", sph(10,180,300,True), [-1,0,0]),
]
W,H=612,512
def proj(M, p, f):
    pc=[sum(M[r][k]*p[k] for k in range(3))+M[r][3] for r in range(3)]
    return (f*pc[0]/pc[2] + (W-1)/2, f*pc[1]/pc[2] + (H-1)/2)
import itertools
pts=[(x,y,z) for x in (-50,50) for y in (-55,55) for z in (-8,8)]
# find f such that all points fit with margin 4% in every camera
def fits(f):
    for _,_,c,xh in cams:
        M=lookat(c,xh)
        for p in pts:
            u,v=proj(M,p,f)
            if not (0.04*W <= u+0.5 <= 0.96*W and 0.04*H <= v+0.5 <= 0.96*H): return False
    return True
lo,hi=100,5000
for _ in range(60):
    m=(lo+hi)/2
    if fits(m): lo=m
    else: hi=m
print("max f", lo)
f = float(sys.argv[1]) if len(sys.argv)>1 else lo
for name,_,c,xh in cams:
    M=lookat(c,xh)
    us=[proj(M,p,f) for p in pts]
    print(name, "u", min(u for u,v in us), max(u for u,v in us), "v", min(v for u,v in us), max(v for u,v in us))

F = 1150.0
I = 100000.0
def r(v, n=10): 
    x = round(v, n)
    return 0.0 if x == 0 else x
roles = {
 "front0": "reflectance and stereo (15 deg off the normal toward -x)",
 "front1": "reflectance and stereo (15 deg off the normal toward +x; baseline to front0 155 mm)",
 "front2": "geometry reconstruction and validation (35 deg off the normal toward -y)",
 "back0": "back side reflectance, transmission from the front lights (10 deg off -z toward -x)",
}
cameras=[]
for name, side, c, xh in cams:
    M = lookat(c, xh)
    cameras.append({"id": name, "side": side, "width": W, "height": H, "fx": F, "fy": F,
        "cx": (W-1)/2, "cy": (H-1)/2, "distortion": [0.0]*5,
        "world_to_camera": [[r(v) for v in row] for row in M], "role": roles[name]})
lights_def = [
 ("f0","front", sph(15,12,290), "specular for front0, near-retroreflection for front1"),
 ("f1","front", sph(15,192,290), "specular for front1, near-retroreflection for front0"),
 ("f2","front", sph(35,90,300), "specular for front2"),
 ("f3","front", sph(29,-90,290), "near-retroreflection for front2"),
 ("f4","front", sph(78,30,300), "grazing (12 deg elevation) from +x+y"),
 ("f5","front", sph(75,200,300), "grazing (15 deg elevation) from -x"),
 ("b0","back", sph(15,0,300,True), "straight-through transmission for front0, near-specular for back0"),
 ("b1","back", sph(15,195,300,True), "straight-through transmission for front1 (15 deg off), near-retroreflection for back0"),
 ("b2","back", sph(35,90,300,True), "straight-through transmission for front2"),
 ("b3","back", sph(78,120,300,True), "grazing (12 deg elevation) from behind, +y side"),
 ("b4","back", sph(70,-45,300,True), "oblique (20 deg elevation) from behind, +x-y side"),
]
lights=[]
for name, side, p, role in lights_def:
    ax = norm([-x for x in p])
    lights.append({"id": name, "side": side, "position": [r(v, 6) for v in p],
        "axis": [r(v, 12) for v in ax], "radius": 3.0, "intensity": [I, I, I], "role": role})
# axis must be exactly toward origin from rounded position: recompute from rounded position
for l in lights:
    l["axis"] = [r(v,12) for v in norm([-x for x in l["position"]])]
man = {"format": "lamina-bundle", "version": 1, "units": "mm",
  "object_plane": {"min": [-50.0, -55.0], "max": [50.0, 55.0]},
  "cameras": cameras, "lights": lights, "captures": [], "masks": {},
  "rig": {"name": "paper",
          "description": "The built-in rig after Deng et al. 2024, Sec. 4.1: three front cameras (two for reflectance and stereo, one for geometry and validation), one back camera, 11 Lambertian disc LEDs (6 front, 5 back, 6 mm across) at specular, near-retroreflection and grazing angles, for objects up to 100 mm x 110 mm in the plane z = 0. See core/rigs/README.md.",
          "generator": "core/rigs/make_paper_rig.py"}}
import sys
out = sys.argv[2] if len(sys.argv) > 2 else "/tmp/rig/paper.json"
with open(out, "w") as fh:
    text = json.dumps(man, indent=2)
    # Keep innermost number lists on one line (vectors, matrix rows).
    import re
    text = re.sub(r"\[\s*([-0-9.e,\s]+?)\s*\]", lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)
    fh.write(text + "\n")
print("wrote", out)
for l in lights_def:
    p=l[2]; d=math.sqrt(sum(x*x for x in p)); print(l[0], [round(x,1) for x in p], "elev", round(math.degrees(math.asin(abs(p[2])/d)),1))
