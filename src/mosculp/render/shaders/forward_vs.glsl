#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
uniform int u_pattern[24];
in vec3 in_pos; in vec3 in_normal; in vec3 in_color; in float in_part;
out vec3 v_pos; out vec3 v_normal; out vec3 v_color; flat out int v_part; out float v_depth;
void main() {
    v_pos = in_pos; v_normal = in_normal; v_color = in_color; v_part = int(in_part + 0.5);
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    // a shadow catcher (the estimated floor) sits at the far plane: it takes shadows where
    // nothing else is drawn but never hides the sculpture (a floor estimate can be wrong)
    if (u_pattern[v_part] == 8) gl_Position.z = gl_Position.w * 0.999999;
}
