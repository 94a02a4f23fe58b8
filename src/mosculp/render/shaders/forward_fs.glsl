#version 330
uniform vec3 u_eye;
uniform int u_nlights;
uniform vec3 u_light_pos[3];
uniform vec3 u_light_col[3];
uniform float u_light_soft[3];
uniform mat4 u_light_vp[3];
uniform sampler2DShadow u_shadow;      // the lights' depth maps side by side (ShadowAtlas)
uniform int u_shadows;
uniform vec3 u_base[24];
uniform int u_pattern[24];
uniform float u_spec[24];
uniform float u_shin[24];
uniform float u_alpha[24];
uniform int u_specular_on;
in vec3 v_pos; in vec3 v_normal; in vec3 v_color; flat in int v_part; in float v_depth;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_info;

float hash(vec3 p) { p = fract(p * 0.3183099 + 0.1); p *= 17.0; return fract(p.x * p.y * p.z * (p.x + p.y + p.z)); }
float noise(vec3 x) {
    vec3 i = floor(x); vec3 f = fract(x); f = f * f * (3.0 - 2.0 * f);
    return mix(mix(mix(hash(i), hash(i + vec3(1,0,0)), f.x), mix(hash(i + vec3(0,1,0)), hash(i + vec3(1,1,0)), f.x), f.y),
               mix(mix(hash(i + vec3(0,0,1)), hash(i + vec3(1,0,1)), f.x), mix(hash(i + vec3(0,1,1)), hash(i + vec3(1,1,1)), f.x), f.y), f.z);
}
float fbm(vec3 p) { float a = 0.5, s = 0.0; for (int i = 0; i < 5; i++) { s += a * noise(p); p *= 2.03; a *= 0.5; } return s; }
vec3 sky(vec3 d) { float t = clamp(d.z * 0.5 + 0.5, 0.0, 1.0); return mix(vec3(0.25, 0.22, 0.2), vec3(0.9, 0.95, 1.0), t)
                   + vec3(3.0) * pow(max(dot(d, normalize(vec3(0.3, -0.4, 0.85))), 0.0), 60.0); }

// one comparison in light i's map at uv (0-1 across that map, clamped to its edge texels)
#include "shadow_lookup.glsl"

void main() {
    int k = v_part;
    int pat = u_pattern[k];
    vec3 p = v_pos;
    vec3 N = normalize(v_normal);
    vec3 V = normalize(u_eye - p);
    if (dot(N, V) < 0.0) N = -N;
    vec3 albedo = u_base[k];
    float spec = u_spec[k], shin = u_shin[k], alpha = u_alpha[k], env = 0.0;
    if (pat == 1) {            // wood: growth rings around the vertical axis, grain along it
        float r = length(p.xy) * 55.0 + fbm(p * vec3(4.0, 4.0, 14.0)) * 5.0;
        float ring = pow(0.5 + 0.5 * sin(r * 6.2832), 3.0);
        albedo *= mix(1.35, 0.55, ring) * (0.9 + 0.2 * noise(p * vec3(300.0, 300.0, 25.0)));
    } else if (pat == 2) {     // marble: turbulent veins
        float t = p.x * 7.0 + p.z * 4.0 + fbm(p * 5.0) * 7.0;
        float vein = pow(1.0 - abs(sin(t * 3.1416)), 10.0);
        albedo = mix(albedo, vec3(0.28, 0.30, 0.34), vein * 0.85) * (0.96 + 0.06 * noise(p * 60.0));
    } else if (pat == 3) {     // leather: pebbled grain bumps the normal
        float g = fbm(p * 220.0);
        vec3 e = vec3(0.002, 0.0, 0.0);
        vec3 grad = vec3(fbm((p + e.xyy) * 220.0) - g, fbm((p + e.yxy) * 220.0) - g, fbm((p + e.yyx) * 220.0) - g);
        N = normalize(N - grad * 2.5);
        albedo *= 0.75 + 0.5 * g;
        spec *= 0.6 + 0.8 * g;
    } else if (pat == 4) {     // tarp: woven coated fabric
        float w = 0.5 + 0.25 * (sin(p.x * 1100.0) + sin((p.y + p.z) * 1100.0));
        albedo *= (0.85 + 0.25 * w) * (0.9 + 0.2 * fbm(p * 20.0));
    } else if (pat == 5) {     // polished metal: mirror of a studio sky
        env = 1.0;
    } else if (pat == 6) {     // glass: Fresnel-weighted reflection, mostly see-through
        float fr = 0.04 + 0.96 * pow(1.0 - max(dot(N, V), 0.0), 5.0);
        alpha = clamp(alpha + fr * 0.6, 0.0, 1.0);
        env = 0.35 + fr;
    } else if (pat == 7) {     // original texture: colours taken from the video
        albedo = v_color;
    } else if (pat == 9) {     // floor: polished light wood boards
        float b = floor(p.x * 6.0);
        albedo *= 0.85 + 0.2 * hash(vec3(b, 1.0, 2.0)) + 0.08 * fbm(p * vec3(2.0, 40.0, 1.0));
    } else if (pat == 10) {    // wall: lightly textured plaster
        albedo *= 0.93 + 0.1 * fbm(p * 12.0);
    }
    vec3 col = albedo * (0.22 + 0.12 * N.z);                    // sky/ground ambient
    float lit = 0.0, total = 0.0;
    for (int i = 0; i < u_nlights; i++) {
        vec3 L = u_light_pos[i] - p; float d = length(L); L /= d;
#ifdef NO_SHADOWS
        float vis = 1.0;
#else
        float vis = u_shadows == 1 ? shadow_at(i, p, N) : 1.0;
#endif
        float ndl = max(dot(N, L), 0.0);
        vec3 H = normalize(L + V);
        float s = u_specular_on == 1 ? spec * pow(max(dot(N, H), 0.0), shin) * (shin + 8.0) / 25.0 : 0.0;
        col += vis * u_light_col[i] * (albedo * ndl * 0.85 + s * ndl);
        lit += vis * length(u_light_col[i]); total += length(u_light_col[i]);
    }
    if (env > 0.0) {
        vec3 R = reflect(-V, N);
        col = mix(col, u_base[k] * sky(R) * (0.5 + 0.5 * lit / max(total, 1e-3)), env * 0.75);
    }
    if (pat == 8) {            // shadow catcher: only the darkening, as opacity
        f_color = vec4(0.0, 0.0, 0.0, 0.55 * (1.0 - lit / max(total, 1e-3)));
        f_info = vec4(v_depth, float(k), 1.0, 0.0);
        return;
    }
    col = col / (1.0 + 0.25 * col);                             // soft shoulder
    f_color = vec4(pow(clamp(col, 0.0, 1.0), vec3(1.0 / 2.2)), alpha);
    f_info = vec4(v_depth, float(k), 1.0, 0.0);
}
