#version 330
uniform int u_peeling;
uniform sampler2D u_peel;
in vec3 v_pos; in vec3 v_normal; in float v_depth;
void main() {
    if (u_peeling == 1 && v_depth <= texelFetch(u_peel, ivec2(gl_FragCoord.xy), 0).r + 1e-5) discard;
}
