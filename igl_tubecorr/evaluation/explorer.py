# ruff: noqa: E501  (the embedded script is minified JavaScript, kept on its own lines)
"""An interactive mode explorer inline in ``report.html`` (no network, no library).

The model's mean, its first modes (scaled to one standard deviation) and the
common triangulation are embedded as base64 float32/int32 arrays; a small
script draws the surface on a ``<canvas>`` (orthographic, faces sorted back to
front, shaded, coloured by the local variability as the mode pictures are),
with one slider per mode (``-3 .. +3`` standard deviations) and rotation by
dragging. Opening the report with ``#selftest`` appended to its address makes
the script move the first slider and check that the picture changed; it
writes the outcome into the page (used by the tests, in headless Chromium).
"""

from __future__ import annotations

import base64
import html
import json

import numpy as np

from igl_tubecorr._geometry import principal_frame
from igl_tubecorr.evaluation.plots import point_sd, unit_label


def _b64(a, dtype):
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def explorer_data(mean, modes, eigenvalues, faces, *, n_modes=5, units=None):
    """The explorer's data (a JSON-ready dict): the shapes in the mean's principal
    frame (long axis along x, so the first view shows the tube across)."""
    mean = np.asarray(mean, dtype=np.float64)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, len(mean), 3)
    # modes without variance (a rank-deficient population) get no slider
    live = int(np.sum(lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)))
    k = int(min(n_modes, live, len(modes)))
    c, E, _ = principal_frame(mean)
    R = E.T
    W = (mean - c) @ R.T
    M = np.stack([np.sqrt(max(lam[i], 0.0)) * modes[i] @ R.T for i in range(k)]) if k else \
        np.zeros((0, len(mean), 3))
    val = point_sd(modes, lam)
    total = max(float(lam.sum()), 1e-300)
    return {
        "n": int(len(mean)), "f": int(len(faces)), "k": k,
        "mean": _b64(W, "<f4"), "modes": _b64(M, "<f4"),
        "faces": _b64(np.asarray(faces), "<i4"), "value": _b64(val, "<f4"),
        "vmax": float(max(val.max(initial=0.0), 1e-30)),
        "share": [float(lam[i] / total) for i in range(k)],
        "radius": float(np.max(np.linalg.norm(W, axis=1))) if len(W) else 1.0,
        "units": unit_label(units),
    }


_SCRIPT = r"""
(function(){
var root=document.getElementById('__ROOT__');
var D=JSON.parse(root.querySelector('script[type="application/json"]').textContent);
function bytes(s){var b=atob(s),u=new Uint8Array(b.length);for(var i=0;i<b.length;i++)u[i]=b.charCodeAt(i);return u.buffer;}
var mean=new Float32Array(bytes(D.mean)),modes=new Float32Array(bytes(D.modes));
var F=new Int32Array(bytes(D.faces)),val=new Float32Array(bytes(D.value));
var n=D.n,nf=D.f,k=D.k,b=new Float32Array(k),X=new Float32Array(3*n);
var cv=root.querySelector('canvas'),ctx=cv.getContext('2d'),st=root.querySelector('.status');
var yaw=0,pitch=0,zoom=1;
var V=[[68,1,84],[72,40,120],[62,74,137],[49,104,142],[38,130,142],[31,158,137],[53,183,121],[109,205,89],[180,222,44],[253,231,37]];
function vir(t){t=Math.max(0,Math.min(1,t))*(V.length-1);var i=Math.min(V.length-2,Math.floor(t)),f=t-i;
 return [V[i][0]+f*(V[i+1][0]-V[i][0]),V[i][1]+f*(V[i+1][1]-V[i][1]),V[i][2]+f*(V[i+1][2]-V[i][2])];}
function shape(){for(var j=0;j<3*n;j++){var x=mean[j];for(var i=0;i<k;i++)x+=b[i]*modes[i*3*n+j];X[j]=x;}}
var order=new Uint32Array(nf),depth=new Float32Array(nf);
function draw(){
 shape();var cy=Math.cos(yaw),sy=Math.sin(yaw),cp=Math.cos(pitch),sp=Math.sin(pitch);
 var W=cv.width,H=cv.height,s=zoom*0.95*Math.min(W/2,H*1.5)/D.radius,P=new Float32Array(3*n);
 for(var v=0;v<n;v++){var x=X[3*v],y=X[3*v+1],z=X[3*v+2];
  var x1=cy*x+sy*z,z1=-sy*x+cy*z,y1=cp*y-sp*z1,z2=sp*y+cp*z1;
  P[3*v]=W/2+s*x1;P[3*v+1]=H/2-s*y1;P[3*v+2]=z2;}
 for(var f=0;f<nf;f++){order[f]=f;depth[f]=P[3*F[3*f]+2]+P[3*F[3*f+1]+2]+P[3*F[3*f+2]+2];}
 order.sort(function(a,c){return depth[a]-depth[c];});
 ctx.fillStyle='#fff';ctx.fillRect(0,0,W,H);
 for(var q=0;q<nf;q++){var f=order[q],a=F[3*f],bb=F[3*f+1],c=F[3*f+2];
  var ux=P[3*bb]-P[3*a],uy=P[3*bb+1]-P[3*a+1],uz=P[3*bb+2]-P[3*a+2],wx=P[3*c]-P[3*a],wy=P[3*c+1]-P[3*a+1],wz=P[3*c+2]-P[3*a+2];
  var nx=uy*wz-uz*wy,ny=uz*wx-ux*wz,nz=ux*wy-uy*wx,nn=Math.sqrt(nx*nx+ny*ny+nz*nz)||1;
  var sh=0.4+0.6*Math.abs((0.25*nx-0.45*ny+0.85*nz)/nn/1.0);
  var col=vir((val[a]+val[bb]+val[c])/3/D.vmax);
  ctx.fillStyle='rgb('+(col[0]*sh|0)+','+(col[1]*sh|0)+','+(col[2]*sh|0)+')';ctx.strokeStyle=ctx.fillStyle;
  ctx.beginPath();ctx.moveTo(P[3*a],P[3*a+1]);ctx.lineTo(P[3*bb],P[3*bb+1]);ctx.lineTo(P[3*c],P[3*c+1]);ctx.closePath();ctx.fill();ctx.stroke();}
 st.textContent='drawn '+nf+' faces';
}
var sl=root.querySelectorAll('input[type=range]');
function label(i){root.querySelector('.v'+i).textContent=(b[i]>=0?'+':'')+b[i].toFixed(1)+' sd';}
for(var i=0;i<sl.length;i++){(function(i){sl[i].addEventListener('input',function(){b[i]=parseFloat(sl[i].value);label(i);draw();});})(i);}
root.querySelector('.reset').addEventListener('click',function(){for(var i=0;i<k;i++){b[i]=0;sl[i].value=0;label(i);}yaw=0;pitch=0;zoom=1;draw();});
var drag=null;
cv.addEventListener('pointerdown',function(e){drag=[e.clientX,e.clientY];cv.setPointerCapture(e.pointerId);});
cv.addEventListener('pointermove',function(e){if(!drag)return;yaw+=0.01*(e.clientX-drag[0]);pitch+=0.01*(e.clientY-drag[1]);drag=[e.clientX,e.clientY];draw();});
cv.addEventListener('pointerup',function(){drag=null;});
cv.addEventListener('wheel',function(e){e.preventDefault();zoom*=Math.exp(-0.001*e.deltaY);draw();},{passive:false});
draw();
if(location.hash==='#selftest'){
 function sig(){var d=ctx.getImageData(0,0,cv.width,cv.height).data,h=0;for(var j=0;j<d.length;j+=4)h=(h*31+d[j]+7*d[j+1]+13*d[j+2])%1000000007;return h;}
 var h0=sig(),ok=k>0;
 if(k>0){sl[0].value=3;sl[0].dispatchEvent(new Event('input'));ok=sig()!==h0;}
 yaw=0.7;draw();var h2=sig();ok=ok&&h2!==h0;
 st.textContent=(ok?'selftest ok':'selftest failed')+': modes '+k+', faces '+nf;
}
})();
"""


def _share(x):
    return "<1%" if x < 0.005 else f"{100 * x:.0f}%"


def explorer_html(mean, modes, eigenvalues, faces, *, n_modes=5, units=None, ident="explorer"):
    """The explorer's HTML (a ``<div>`` with its data and script), for one model."""
    d = explorer_data(mean, modes, eigenvalues, faces, n_modes=n_modes, units=units)
    sliders = "".join(
        f"<label>mode {i + 1} ({_share(d['share'][i])} of variance) "
        f"<input type='range' min='-3' max='3' step='0.1' value='0'> "
        f"<span class='v{i}'>+0.0 sd</span></label><br>" for i in range(d["k"]))
    data = json.dumps(d).replace("</", "<\\/")
    ident = html.escape(ident)
    return (
        f"<div id='{ident}' class='explorer'>"
        f"<script type='application/json'>{data}</script>"
        f"<canvas width='1000' height='420' style='width:100%;max-width:1000px;"
        f"border:1px solid #ddd;touch-action:none;cursor:grab'></canvas>"
        f"<div class='sliders'>{sliders}<button class='reset' type='button'>reset</button> "
        f"<span class='status note'>the explorer needs JavaScript</span></div>"
        f"<script>{_SCRIPT.replace('__ROOT__', ident)}</script></div>"
    )
