#pragma once
// Phase lobes; codes and formulas match render/phase.py (LOBES). mu = cos(angle between
// the direction light travels and the direction toward the eye): g > 0 is forward.
#include "common.h"

#define INV_4PI 0.07957747154594767f

inline float phase_lobe(float type, float g, float mu) {
    float d = 1.0f + g * g - 2.0f * g * mu;
    float hg = INV_4PI * (1.0f - g * g) / (d * sqrt(d));
    if (type == 1.0f) return hg;
    if (type == 2.0f) return 0.05968310365946075f * (1.0f + mu * mu);       // 3/(16 pi)
    if (type == 3.0f) return hg * 1.5f * (1.0f + mu * mu) / (2.0f + g * g);  // Cornette-Shanks
    return INV_4PI;
}

inline float phase_eval(__global const Volume *v, float mu) {
    float p = v->lobe_w.x * phase_lobe(v->lobe_type.x, v->lobe_g.x, mu);
    if (v->lobe_w.y > 0.0f) p += v->lobe_w.y * phase_lobe(v->lobe_type.y, v->lobe_g.y, mu);
    if (v->lobe_w.z > 0.0f) p += v->lobe_w.z * phase_lobe(v->lobe_type.z, v->lobe_g.z, mu);
    if (v->lobe_w.w > 0.0f) p += v->lobe_w.w * phase_lobe(v->lobe_type.w, v->lobe_g.w, mu);
    return p;
}
