#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
uniform int u_at_far;
in vec3 in_pos; in vec3 in_normal;
out vec3 v_pos; out vec3 v_normal; out float v_depth;
void main() {
    v_pos = in_pos; v_normal = in_normal;
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    if (u_at_far == 1) gl_Position.z = gl_Position.w * 0.999999;     // as the shadow catcher
}
