"""Evidence for the torso-core shapes (README "Choices"): arm_left_2_link vs the torso core of
torso_lift_link in pybullet, the core as its real (concave) triangle mesh and as the convex hull
of the whole mesh, arm_left_2 as its convex hull (conservative). Random configurations within the
joint limits, then a dense grid over (arm_left_1, arm_left_2), which alone set arm_left_2's pose
relative to the torso.

    .venv/bin/python operators/kinematics/scripts/torso_gap_check.py [N_RANDOM] [SEED]
"""
import re, sys
from pathlib import Path
import numpy as np, pybullet as p
R=str(next(Path(__file__).resolve().parents[3].glob('.venv/lib/python3*/site-packages/cmeel.prefix/share/example-robot-data/robots/tiago_description'))) + ''
URDF=R+'/robots/tiago_dual.urdf'
def dae(path, scale=(1,1,1)):
    s=open(path).read()
    pos=np.array(re.search(r'positions-array" count="\d+">([^<]*)<',s).group(1).split(),float).reshape(-1,3)*np.array(scale)
    tri=re.search(r'<triangles count="(\d+)">(.*?)</triangles>',s,re.S)
    stride=len(re.findall(r'<input offset',tri.group(2)))
    pidx=np.array(re.search(r'<p>([^<]*)</p>',tri.group(2)).group(1).split(),int).reshape(-1,stride)[:,0]
    used=sorted(set(pidx)); remap={v:i for i,v in enumerate(used)}
    idx=[remap[v] for v in pidx]
    if np.prod(scale)<0: # mirrored: flip winding
        idx=[x for t in np.array(idx).reshape(-1,3)[:,::-1] for x in t]
    return pos[used].tolist(), [int(i) for i in idx]
p.connect(p.DIRECT)
sys.path.insert(0,str(Path(__file__).resolve().parents[3])); from sim_bridge.robot import prepare_urdf
robot=p.loadURDF(str(prepare_urdf()),useFixedBase=True)
names={p.getJointInfo(robot,j)[12].decode():j for j in range(p.getNumJoints(robot))}
jn={p.getJointInfo(robot,j)[1].decode():j for j in range(p.getNumJoints(robot))}
chain=['torso_lift_joint']+['arm_left_%d_joint'%i for i in range(1,8)]
lim=[p.getJointInfo(robot,jn[j])[8:10] for j in chain]
cv,ci=dae(R+'/meshes/torso/torso_lift_collision_core.dae')
av,ai=dae(R+'/meshes/arm/arm_2_collision.dae',(1,1,-1))
# torso core: the real (concave) triangle mesh, static; and its convex hull
core_tri=p.createMultiBody(0,p.createCollisionShape(p.GEOM_MESH,vertices=cv,indices=ci,flags=p.GEOM_FORCE_CONCAVE_TRIMESH))
core_hull=p.createMultiBody(0,p.createCollisionShape(p.GEOM_MESH,vertices=cv))
arm2=p.createMultiBody(0,p.createCollisionShape(p.GEOM_MESH,vertices=av))  # convex hull of arm_2 (conservative)
for b in (core_tri,core_hull,arm2):
    for o in (robot,core_tri,core_hull,arm2):
        if o!=b: p.setCollisionFilterPair(b,o,-1,-1,0)
def frame(link):
    st=p.getLinkState(robot,names[link],computeForwardKinematics=True); return st[4],st[5]
def dist(a,b):
    cps=p.getClosestPoints(a,b,1.0)
    return min(c[8] for c in cps) if cps else 1.0
def eval_q(q):
    for j,v in zip(chain,q): p.resetJointState(robot,jn[j],v)
    tp,tq=frame('torso_lift_link'); ap,aq=frame('arm_left_2_link')
    p.resetBasePositionAndOrientation(core_tri,tp,tq); p.resetBasePositionAndOrientation(core_hull,tp,tq); p.resetBasePositionAndOrientation(arm2,ap,aq)
    return dist(arm2,core_hull), dist(arm2,core_tri)
rng=np.random.default_rng(int(sys.argv[2]) if len(sys.argv)>2 else 1)
N=int(sys.argv[1]) if len(sys.argv)>1 else 20000
hull_hits=0; real_hits=0; min_real=1.0; worst=None
for k in range(N):
    q=[rng.uniform(lo,hi) for lo,hi in lim]
    dh,dr=eval_q(q)
    if dh<0: hull_hits+=1
    if dr<0: real_hits+=1
    if dr<min_real: min_real=dr; worst=q
print(f"{N} random configurations within limits: hull of torso core hit by arm_left_2 hull: {hull_hits}; real torso core mesh hit: {real_hits}; min real distance {min_real:.4f} m at q={np.round(worst,3).tolist()}")
# arm_left_2's possible poses relative to torso_lift depend only on arm_left_1 and arm_left_2: a dense grid
g=[]
for a1 in np.linspace(*lim[1],120):
    for a2 in np.linspace(*lim[2],120):
        q=[0.0,a1,a2,0,0,0,0,0]; g.append((eval_q(q),a1,a2))
print("grid 120x120 over (arm_left_1, arm_left_2), limits:", "hull hits", sum(d[0]<0 for d,_,_ in g), "real hits", sum(d[1]<0 for d,_,_ in g), "min real distance %.4f"%min(d[1] for d,_,_ in g), "min hull distance %.4f"%min(d[0] for d,_,_ in g))
