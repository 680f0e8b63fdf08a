# ruff: noqa: E501  (the embedded script is minified JavaScript, kept on its own lines)
"""An interactive mode explorer inline in ``report.html`` (no network, no library).

The model's mean, its first modes (scaled to one standard deviation), their
signed normal displacements and the common triangulation are embedded as
base64 float32/int32 arrays; a small script draws the surface on a
``<canvas>`` (orthographic, faces sorted back to front, shaded), coloured by
the signed normal displacement of the current shape from the mean (a
diverging map, limits symmetric about 0, with a colour bar), with one slider
per mode spanning that mode's range (:func:`~igl_tubecorr.evaluation.plots.mode_range`:
``+-2`` sd within the training scores by default, shown beside it), a
readout of the current standard deviations, an *animate* button that sweeps
the first mode through its range, and rotation by dragging. Opening the
report with ``#selftest`` appended to its address makes the script move the
first slider and check that the picture changed; it writes the outcome into
the page (used by the tests, in headless Chromium).
"""

from __future__ import annotations

import base64
import html
import json

import numpy as np

from igl_tubecorr._geometry import principal_frame
from igl_tubecorr.evaluation.plots import (
    MODE_SD,
    live_modes,
    mode_range,
    normal_displacement,
    unit_label,
)


def _b64(a, dtype):
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def explorer_data(mean, modes, eigenvalues, faces, *, n_modes=5, units=None, scores=None,
                  sd=MODE_SD, clip=True):
    """The explorer's data (a JSON-ready dict): the shapes in the mean's principal
    frame (long axis along x, so the first view shows the tube across), each
    mode's slider range ``lo, hi`` in standard deviations (``scores (n_s, k)``
    the training scores in sd, :func:`~igl_tubecorr.evaluation.plots.mode_range`)
    and its normal displacement at ``+1 sd``."""
    mean = np.asarray(mean, dtype=np.float64)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, len(mean), 3)
    # modes without variance (a rank-deficient population) get no slider
    live = live_modes(lam)[: max(0, int(n_modes))]
    k = len(live)
    c, E, _ = principal_frame(mean)
    R = E.T
    W = (mean - c) @ R.T
    M = np.stack([np.sqrt(max(lam[i], 0.0)) * modes[i] @ R.T for i in live]) if k else \
        np.zeros((0, len(mean), 3))
    D = normal_displacement(mean, modes[live], lam[live], faces) if k else \
        np.zeros((0, len(mean)))
    # on the slider's grid of 0.01 sd, inside the range (so 0 and the readout's values
    # are slider positions)
    ranges = [(np.ceil(lo * 100 - 1e-9) / 100, np.floor(hi * 100 + 1e-9) / 100) for lo, hi in
              (mode_range(None if scores is None else np.asarray(scores)[:, i], sd=sd,
                          clip=clip) for i in live)]
    vmax = max([max(abs(lo), abs(hi)) * float(np.max(np.abs(D[r]), initial=0.0))
                for r, (lo, hi) in enumerate(ranges)] + [1e-30])
    total = max(float(lam.sum()), 1e-300)
    return {
        "n": int(len(mean)), "f": int(len(faces)), "k": k,
        "mean": _b64(W, "<f4"), "modes": _b64(M, "<f4"), "normal": _b64(D, "<f4"),
        "faces": _b64(np.asarray(faces), "<i4"),
        "vmax": float(vmax), "lo": [float(r[0]) for r in ranges],
        "hi": [float(r[1]) for r in ranges], "mode": [int(i) + 1 for i in live],
        "share": [float(lam[i] / total) for i in live],
        "radius": float(np.max(np.linalg.norm(W, axis=1))) if len(W) else 1.0,
        "units": unit_label(units),
    }


_SCRIPT = r"""
(function(){
var root=document.getElementById('__ROOT__');
var D=JSON.parse(root.querySelector('script[type="application/json"]').textContent);
function bytes(s){var b=atob(s),u=new Uint8Array(b.length);for(var i=0;i<b.length;i++)u[i]=b.charCodeAt(i);return u.buffer;}
var mean=new Float32Array(bytes(D.mean)),modes=new Float32Array(bytes(D.modes));
var F=new Int32Array(bytes(D.faces)),nrm=new Float32Array(bytes(D.normal));
var n=D.n,nf=D.f,k=D.k,b=new Float32Array(k),X=new Float32Array(3*n),val=new Float32Array(n);
var cv=root.querySelector('canvas.view'),ctx=cv.getContext('2d'),st=root.querySelector('.status');
var rd=root.querySelector('.readout');
var yaw=0,pitch=0,zoom=1,timer=null;
var C=[[5,48,97],[33,102,172],[67,147,195],[146,197,222],[209,229,240],[247,247,247],[253,219,199],[244,165,130],[214,96,77],[178,24,43],[103,0,31]];
function div(t){t=Math.max(0,Math.min(1,t))*(C.length-1);var i=Math.min(C.length-2,Math.floor(t)),f=t-i;
 return [C[i][0]+f*(C[i+1][0]-C[i][0]),C[i][1]+f*(C[i+1][1]-C[i][1]),C[i][2]+f*(C[i+1][2]-C[i][2])];}
function shape(){for(var j=0;j<3*n;j++){var x=mean[j];for(var i=0;i<k;i++)x+=b[i]*modes[i*3*n+j];X[j]=x;}
 for(var v=0;v<n;v++){var d=0;for(var i=0;i<k;i++)d+=b[i]*nrm[i*n+v];val[v]=d;}}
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
  var sh=0.45+0.55*Math.abs((0.25*nx-0.45*ny+0.85*nz)/nn/1.0);
  var col=div(0.5+0.5*(val[a]+val[bb]+val[c])/3/D.vmax);
  ctx.fillStyle='rgb('+(col[0]*sh|0)+','+(col[1]*sh|0)+','+(col[2]*sh|0)+')';ctx.strokeStyle=ctx.fillStyle;
  ctx.beginPath();ctx.moveTo(P[3*a],P[3*a+1]);ctx.lineTo(P[3*bb],P[3*bb+1]);ctx.lineTo(P[3*c],P[3*c+1]);ctx.closePath();ctx.fill();ctx.stroke();}
 st.textContent='drawn '+nf+' faces';
}
function fmt(x){return (x>=0?'+':'\u2212')+Math.abs(x).toFixed(2)+' sd';}
function readout(){var t=[];for(var i=0;i<k;i++)t.push('mode '+D.mode[i]+': '+fmt(b[i]));rd.textContent=k?t.join(', '):'mean (no mode with variance)';}
var sl=root.querySelectorAll('input[type=range]');
function label(i){root.querySelector('.v'+i).textContent=fmt(b[i]);}
function set(i,x){b[i]=x;sl[i].value=x;label(i);}
for(var i=0;i<sl.length;i++){(function(i){sl[i].addEventListener('input',function(){b[i]=parseFloat(sl[i].value);label(i);readout();draw();});})(i);}
root.querySelector('.reset').addEventListener('click',function(){stop();for(var i=0;i<k;i++)set(i,0);yaw=0;pitch=0;zoom=1;readout();draw();});
var an=root.querySelector('.animate');
function stop(){if(timer){clearInterval(timer);timer=null;an.textContent='animate';}}
an.addEventListener('click',function(){if(timer){stop();return;}if(!k)return;var t=0;an.textContent='stop';
 timer=setInterval(function(){t+=0.05;var x=0.5*(D.lo[0]+D.hi[0])+0.5*(D.hi[0]-D.lo[0])*Math.sin(t);set(0,Math.round(x*100)/100);readout();draw();},60);});
var cb=root.querySelector('canvas.bar');if(cb){var g=cb.getContext('2d');for(var x=0;x<cb.width;x++){var c=div(x/(cb.width-1));g.fillStyle='rgb('+(c[0]|0)+','+(c[1]|0)+','+(c[2]|0)+')';g.fillRect(x,0,1,cb.height);}}
var drag=null;
cv.addEventListener('pointerdown',function(e){drag=[e.clientX,e.clientY];cv.setPointerCapture(e.pointerId);});
cv.addEventListener('pointermove',function(e){if(!drag)return;yaw+=0.01*(e.clientX-drag[0]);pitch+=0.01*(e.clientY-drag[1]);drag=[e.clientX,e.clientY];draw();});
cv.addEventListener('pointerup',function(){drag=null;});
cv.addEventListener('wheel',function(e){e.preventDefault();zoom*=Math.exp(-0.001*e.deltaY);draw();},{passive:false});
readout();draw();
if(location.hash==='#selftest'){
 function sig(){var d=ctx.getImageData(0,0,cv.width,cv.height).data,h=0;for(var j=0;j<d.length;j+=4)h=(h*31+d[j]+7*d[j+1]+13*d[j+2])%1000000007;return h;}
 var h0=sig(),ok=k>0;
 if(k>0){sl[0].value=D.hi[0];sl[0].dispatchEvent(new Event('input'));ok=sig()!==h0;}
 yaw=0.7;draw();var h2=sig();ok=ok&&h2!==h0;
 st.textContent=(ok?'selftest ok':'selftest failed')+': modes '+k+', faces '+nf;
}
var q=/[?&]explorer-set=([0-9]+):(-?[0-9.]+)/.exec(location.search+location.hash.replace('#','&'));
if(q){var i=parseInt(q[1]);if(i<k){sl[i].value=q[2];sl[i].dispatchEvent(new Event('input',{bubbles:true}));}
 root.setAttribute('data-readout',rd.textContent);root.setAttribute('data-slider',i<k?sl[i].value:'none');}
})();
"""


def _share(x):
    return "<1%" if x < 0.005 else f"{100 * x:.0f}%"


def _sd(x):
    return f"{x:+.2f} sd".replace("-", "\u2212")


def explorer_html(mean, modes, eigenvalues, faces, *, n_modes=5, units=None, ident="explorer",
                  scores=None, sd=MODE_SD, clip=True):
    """The explorer's HTML (a ``<div>`` with its data and script), for one model.

    Each mode's slider spans its range (``+-sd``, within the training ``scores``
    when ``clip``), shown beside it. ``URL?explorer-set=I:S`` (or
    ``#explorer-set=I:S``) opens the page with slider ``I`` at ``S`` sd and
    writes the readout into the ``data-readout`` attribute of the explorer's
    ``<div>`` (for tests in a headless browser).
    """
    d = explorer_data(mean, modes, eigenvalues, faces, n_modes=n_modes, units=units,
                      scores=scores, sd=sd, clip=clip)
    sliders = "".join(
        f"<label>mode {d['mode'][i]} ({_share(d['share'][i])} of variance) "
        f"<span class='note'>{_sd(d['lo'][i])}</span> "
        f"<input type='range' min='{d['lo'][i]:.2f}' max='{d['hi'][i]:.2f}' step='0.01' "
        f"value='0'> <span class='note'>{_sd(d['hi'][i])}</span> "
        f"<b class='v{i}'>+0.00 sd</b></label><br>" for i in range(d["k"]))
    rng = (f"± {sd:g} sd, within the training shapes' scores" if clip else
           f"± {sd:g} sd")
    vm = d["vmax"]
    u = html.escape(d["units"])
    data = json.dumps(d).replace("</", "<\\/")
    ident = html.escape(ident)
    return (
        f"<div id='{ident}' class='explorer'>"
        f"<script type='application/json'>{data}</script>"
        f"<canvas class='view' width='1000' height='420' style='width:100%;max-width:1000px;"
        f"border:1px solid #ddd;touch-action:none;cursor:grab'></canvas>"
        f"<div class='colorbar note'>normal displacement from the mean [{u}]: "
        f"<span>{-vm:.3g}</span> <canvas class='bar' width='240' height='12' "
        f"style='vertical-align:middle'></canvas> <span>+{vm:.3g}</span> "
        f"(blue inward, red outward)</div>"
        f"<div class='note'>Slider range: {html.escape(rng)}. Now: "
        f"<b class='readout'>mean</b></div>"
        f"<div class='sliders'>{sliders}<button class='animate' type='button'>animate</button> "
        f"<button class='reset' type='button'>reset</button> "
        f"<span class='status note'>the explorer needs JavaScript</span></div>"
        f"<script>{_SCRIPT.replace('__ROOT__', ident)}</script></div>"
    )
