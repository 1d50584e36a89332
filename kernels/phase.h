#pragma once
// Phase lobes; codes and formulas match render/phase.py (LOBES). mu = cos(angle between
// the direction light travels and the direction toward the eye): g > 0 is forward.
#include "common.h"

#define INV_4PI 0.07957747154594767f

// Every lobe is amp * (1 + c mu^2) / d^1.5 with d = 1 + g^2 - 2 g mu (g = 0 for the
// isotropic and Rayleigh lobes): one square root and one division whatever the type, no
// per-type branch (a vectorised branch costs both of its paths).
INLINE float phase_lobe(float type, float g, float mu) {
    float gg = g * g;
    float amp = type == 1.0f ? INV_4PI * (1.0f - gg)                          // Henyey-Greenstein
              : type == 2.0f ? 0.05968310365946075f                           // Rayleigh, 3/(16 pi)
              : type == 3.0f ? 1.5f * INV_4PI * (1.0f - gg) / (2.0f + gg)      // Cornette-Shanks
              : INV_4PI;                                                       // isotropic
    float c = (type == 2.0f || type == 3.0f) ? 1.0f : 0.0f;
    float d = 1.0f + gg - 2.0f * g * mu;
    return amp * (1.0f + c * mu * mu) / (d * sqrt_inline(d));
}

#define MAX_LOBES 4  // render/phase.py MAX_LOBES

// The first n lobes (unused ones have weight 0). Written out, not looped: an inner loop
// keeps PoCL from vectorising a kernel; n is a constant in the light sweep's kernels, and
// the lobes beyond the phase's own are not skipped by a test of their weight: that would
// load them under a condition, which PoCL's vectoriser rejects.
INLINE float phase_eval_n(__global const Volume *v, float mu, int n) {
    float p = v->lobe_w[0] * phase_lobe(v->lobe_type[0], v->lobe_g[0], mu);
    if (n > 1) p += v->lobe_w[1] * phase_lobe(v->lobe_type[1], v->lobe_g[1], mu);
    if (n > 2) p += v->lobe_w[2] * phase_lobe(v->lobe_type[2], v->lobe_g[2], mu);
    if (n > 3) p += v->lobe_w[3] * phase_lobe(v->lobe_type[3], v->lobe_g[3], mu);
    return p;
}

INLINE float phase_eval(__global const Volume *v, float mu) { return phase_eval_n(v, mu, MAX_LOBES); }
