#!/usr/bin/env python3
"""Prototype (not part of the tool): the rotation of sharphdr's alignment re-fitted to per-tile
phase-correlation shifts, on the dev evaluation brackets. See README.md (Alignment).

  python3 scripts/align_tiles_proto.py SIGMA CASE...      (T=96 tile side from the environment)

For each case runs `sharphdr merge --no-deblur --report` (once, cached in OUT), warps each frame
by its estimate, histogram-matches it to the reference, smooths both by SIGMA, measures each
tile's shift by phase correlation and fits (dx, dy, theta) to them (Huber-like reweighting),
4 rounds; prints the centroid-consistent errors before and after, and writes
OUT/CASE.tilerot.json (the bitmap/Gauss-Newton shift with the tiles' rotation) for
`merge --alignment-in`. With REFIT=1 in the environment the shift is then re-fitted at the
tiles' rotation (translation-only Gauss-Newton on smoothed, histogram-matched planes, as the
tool's refinement) and that motion is written instead.
"""
import json, subprocess, os, sys, numpy as np, cv2
ROOT=os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
D=os.environ.get('DEV', os.path.join(ROOT,'target','evalout','dev'))
BIN=os.path.join(ROOT,'target','release','sharphdr')
OUT=os.environ.get('OUT','/tmp/proto')
os.makedirs(OUT, exist_ok=True)
def centroid(k):
    k=np.array(k,float); n=k.shape[0]; y,x=np.mgrid[0:n,0:n]; s=k.sum()
    return (x*k).sum()/s-n//2, (y*k).sum()/s-n//2
def grey(p):
    im=cv2.imread(p, cv2.IMREAD_UNCHANGED).astype(np.float32)
    if im.ndim==3: im=im.mean(axis=2)
    return im
def warp(im, t, c):
    th=np.radians(t['theta_deg']); A=np.array([[np.cos(th),np.sin(th)],[-np.sin(th),np.cos(th)]])
    b=np.array(c)+np.array([t['dx'],t['dy']])-A@np.array(c)
    M=np.hstack([A,b[:,None]]).astype(np.float64)
    h,w=im.shape
    out=cv2.warpAffine(im,M,(w,h),flags=cv2.INTER_LINEAR|cv2.WARP_INVERSE_MAP,borderMode=cv2.BORDER_CONSTANT,borderValue=np.nan)
    return out
def hmatch(src, ref, mask):
    s=np.sort(src[mask]); r=np.sort(ref[mask])
    q=np.linspace(0,1,257)
    sq=np.quantile(s,q); rq=np.quantile(r,q)
    sq,idx=np.unique(sq,return_index=True)
    return np.interp(src, sq, rq[idx])
def tile_refine(ref, mov, t, sigma, T=96, lo=4, hi=251):
    h,w=ref.shape; c=((w-1)/2,(h-1)/2)
    wm=warp(mov,t,c)
    valid=np.isfinite(wm)&(ref>lo)&(ref<hi)&(np.nan_to_num(wm)>lo)&(np.nan_to_num(wm)<hi)
    wm2=np.where(np.isfinite(wm),wm,0)
    m=hmatch(wm2,ref,valid)
    a=cv2.GaussianBlur(ref,(0,0),sigma); b=cv2.GaussianBlur(m.astype(np.float32),(0,0),sigma)
    pts=[];sh=[];wt=[]
    win=cv2.createHanningWindow((T,T),cv2.CV_32F)
    for y0 in range(0,h-T+1,T//2):
        for x0 in range(0,w-T+1,T//2):
            v=valid[y0:y0+T,x0:x0+T]
            if v.mean()<0.6: continue
            ta=a[y0:y0+T,x0:x0+T].copy(); tb=b[y0:y0+T,x0:x0+T].copy()
            if ta.std()<2: continue
            (sx,sy),resp=cv2.phaseCorrelate(ta.astype(np.float32),tb.astype(np.float32),win)
            if not (np.isfinite(sx) and np.isfinite(sy) and np.isfinite(resp)) or abs(sx)>T/4 or abs(sy)>T/4: continue
            pts.append((x0+T/2-c[0],y0+T/2-c[1])); sh.append((sx,sy)); wt.append(max(resp,1e-3))
    pts=np.array(pts); sh=np.array(sh); wt=np.array(wt)
    if len(pts)<4: return t, 0
    # model: residual displacement u(p) = d + theta*[qy, -qx] (small angle, our convention)
    wts=wt.copy()
    for it in range(10):
        Am=[];bm=[];ww=[]
        for (qx,qy),(sx,sy),wv in zip(pts,sh,wts):
            Am.append([1,0,qy]); bm.append(sx); ww.append(wv)
            Am.append([0,1,-qx]); bm.append(sy); ww.append(wv)
        Am=np.array(Am);bm=np.array(bm);ww=np.array(ww)
        sol=np.linalg.lstsq(Am*np.sqrt(ww)[:,None],bm*np.sqrt(ww),rcond=None)[0]
        r=(Am@sol-bm).reshape(-1,2); rn=np.hypot(r[:,0],r[:,1])
        wts=wt*np.minimum(1,1.0/np.maximum(rn,1e-9))
    ddx,ddy,dth=sol
    # the fitted residual motion (small angle) adds to the estimate: checked on the dev
    # brackets, where it lowers the rotation errors
    return dict(dx=t['dx']+ddx, dy=t['dy']+ddy, theta_deg=t['theta_deg']+np.degrees(dth)), len(pts)
def shift_refit(ref, mov, t, sigma=3.0, iters=15, lo=3, hi=252, huber=6.0):
    """Translation-only Gauss-Newton at fixed rotation on histogram-matched, smoothed planes
    (as sharphdr's refinement, without its rotation)."""
    h,w=ref.shape; c=((w-1)/2,(h-1)/2)
    t=dict(t)
    a=cv2.GaussianBlur(ref,(0,0),sigma)
    ua=cv2.GaussianBlur(((ref>lo)&(ref<hi)).astype(np.float32),(0,0),sigma)>=0.999
    for _ in range(iters):
        wm=warp(mov,t,c)
        fin=np.isfinite(wm); wm0=np.where(fin,wm,0)
        um=cv2.GaussianBlur(((wm0>lo)&(wm0<hi)&fin).astype(np.float32),(0,0),sigma)>=0.999
        valid=ua&um
        m=hmatch(wm0,ref,valid&fin).astype(np.float32)
        b=cv2.GaussianBlur(m,(0,0),sigma)
        gy,gx=np.gradient(b)
        r=(b-a)[valid]; gx=gx[valid]; gy=gy[valid]
        wt=np.where(np.abs(r)<=huber,1.0,huber/np.maximum(np.abs(r),1e-9))
        A=np.array([[np.sum(wt*gx*gx),np.sum(wt*gx*gy)],[np.sum(wt*gx*gy),np.sum(wt*gy*gy)]])
        bb=-np.array([np.sum(wt*gx*r),np.sum(wt*gy*r)])
        d=np.linalg.solve(A,bb)
        # the warped image samples mov at A(p-c)+c+d; a residual shift of the warped plane by s
        # moves the sample point by A^T... small angles: d in frame coordinates ~ d in warped ones
        th=np.radians(t['theta_deg']); R=np.array([[np.cos(th),np.sin(th)],[-np.sin(th),np.cos(th)]])
        dd=R@d
        t['dx']+=float(np.clip(dd[0],-1,1)); t['dy']+=float(np.clip(dd[1],-1,1))
        if np.abs(d).max()<5e-3: break
    return t
def run(case, sigma):
    tr=json.load(open(f'{D}/{case}/truth.json'))
    fr=tr['frames']; files=[f'{D}/{case}/{f["file"]}' for f in fr]
    rep=f'{OUT}/{case}.json'
    if not os.path.exists(rep):
        cmd=[BIN,'merge',*files,'-o',f'{OUT}/{case}.exr','--no-deblur','--report',rep]
        if not files[0].endswith('.jpg'): cmd+=['--times',open(f'{D}/{case}/times.txt').read().strip()]
        subprocess.run(cmd,check=True,capture_output=True)
    al=json.load(open(rep))['alignment']
    r=tr['reference']; ref=grey(files[r]); mur=centroid(fr[r]['kernel'])
    out=[]
    NEW=[dict(a) for a in al]
    for i,f in enumerate(fr):
        if i==r: continue
        mov=grey(files[i])
        t2=al[i]
        for _ in range(4): t2,n=tile_refine(ref,mov,t2,sigma,T=int(os.environ.get('T','96')))
        th=np.radians(f['theta_deg']); A=np.array([[np.cos(th),np.sin(th)],[-np.sin(th),np.cos(th)]])
        mu=centroid(f['kernel']); cent=np.array([f['dx'],f['dy']])+np.array(mu)-A@np.array(mur)
        def err(t): return np.hypot(t['dx']-cent[0],t['dy']-cent[1]), abs(t['theta_deg']-f['theta_deg'])
        e0=err(al[i]); e1=err(t2)
        out.append((i,e0,e1,n))
        if os.environ.get('REFIT'):
            t3=shift_refit(ref,mov,dict(dx=al[i]['dx'],dy=al[i]['dy'],theta_deg=t2['theta_deg']))
            e3=err(t3)
            print(f'{case:26s} {i} refit shift {e3[0]:6.2f}px {e3[1]:.3f}deg',flush=True)
            NEW[i]=t3
        else:
            NEW[i]=dict(dx=al[i]['dx'],dy=al[i]['dy'],theta_deg=t2['theta_deg'])
        print(f'{case:26s} {i} before {e0[0]:6.2f}px {e0[1]:.3f}deg  after {e1[0]:6.2f}px {e1[1]:.3f}deg  tiles {n}',flush=True)
    json.dump(NEW,open(f'{OUT}/{case}.tilerot.json','w'))
    return out
if __name__=='__main__':
    sigma=float(sys.argv[1]); cases=sys.argv[2:]
    for c in cases: run(c,sigma)
