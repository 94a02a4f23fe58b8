#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
in vec3 in_pos;
out float v_depth;
void main() {
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
