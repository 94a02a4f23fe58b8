#version 330
uniform vec3 u_eye;
uniform int u_nlights;
uniform float u_light_soft[3];
uniform mat4 u_light_vp[3];
uniform sampler2DShadow u_shadow;      // the lights' depth maps side by side (ShadowAtlas)
uniform int u_shadows;
uniform int u_peeling;
uniform int u_fast;
uniform sampler2D u_peel;
in vec3 v_pos; in vec3 v_normal; in float v_depth;
layout(location = 0) out vec4 g_pos;
layout(location = 1) out vec4 g_normal;
layout(location = 2) out vec4 g_vis;
#include "shadow_lookup.glsl"


// u_fast: the 5x5 lookup only where the kernel's centre and corners disagree (else their value)
float shadow_fast(int i, vec3 p, vec3 n) {
    vec4 q = u_light_vp[i] * vec4(p + n * 0.004, 1.0);
    vec3 c = q.xyz / q.w * 0.5 + 0.5;
    if (c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0 || c.z > 1.0) return 1.0;
    vec2 texel = vec2(u_light_soft[i] / float(textureSize(u_shadow, 0).y));
    float s = 0.0;
    for (int k = 0; k < 5; k++) {
        vec2 o = k == 0 ? vec2(0.0) : vec2(k < 3 ? -2.0 : 2.0, (k % 2 == 1) ? -2.0 : 2.0);
        s += shadow_tap(i, c.xy + o * texel, c.z - 0.0015);
    }
    if (s == 5.0) return 1.0;
    if (s == 0.0) return 0.0;
    return shadow_at(i, p, n);
}
void main() {
    if (u_peeling == 1 && v_depth <= texelFetch(u_peel, ivec2(gl_FragCoord.xy), 0).r + 1e-5) discard;
    vec3 N = normalize(v_normal);
    if (dot(N, normalize(u_eye - v_pos)) < 0.0) N = -N;
    vec3 vis = vec3(1.0);
    for (int i = 0; i < u_nlights; i++)
        if (u_shadows == 1) vis[i] = u_fast == 1 ? shadow_fast(i, v_pos, N) : shadow_at(i, v_pos, N);
    g_pos = vec4(v_pos, v_depth);                           // (cleared to 0: empty)
    g_normal = vec4(v_normal, float(gl_PrimitiveID + 1));
    g_vis = vec4(vis, 1.0);
}
