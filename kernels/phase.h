#pragma once
// Phase lobes; codes and formulas match render/phase.py (LOBES). mu = cos(angle between
// the direction light travels and the direction toward the eye): g > 0 is forward.
#include "common.h"

#define INV_4PI 0.07957747154594767f

INLINE float phase_lobe(float type, float g, float mu) {
    float d = 1.0f + g * g - 2.0f * g * mu;
    float hg = INV_4PI * (1.0f - g * g) / (d * sqrt(d));
    if (type == 1.0f) return hg;
    if (type == 2.0f) return 0.05968310365946075f * (1.0f + mu * mu);       // 3/(16 pi)
    if (type == 3.0f) return hg * 1.5f * (1.0f + mu * mu) / (2.0f + g * g);  // Cornette-Shanks
    return INV_4PI;
}

INLINE float phase_eval(__global const Volume *v, float mu) {
    // written out, not looped: an inner loop keeps PoCL from vectorising the sweep
    float p = v->lobe_w[0] * phase_lobe(v->lobe_type[0], v->lobe_g[0], mu);
    if (v->lobe_w[1] > 0.0f) p += v->lobe_w[1] * phase_lobe(v->lobe_type[1], v->lobe_g[1], mu);
    if (v->lobe_w[2] > 0.0f) p += v->lobe_w[2] * phase_lobe(v->lobe_type[2], v->lobe_g[2], mu);
    if (v->lobe_w[3] > 0.0f) p += v->lobe_w[3] * phase_lobe(v->lobe_type[3], v->lobe_g[3], mu);
    return p;
}
