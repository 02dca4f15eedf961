/* Pinhole camera. Film position (fx, fy) is in pixels from the top-left corner; the box pixel
 * filter is the uniform jitter of (fx, fy) inside the pixel, done by the caller. */

inline Ray camera_ray(global const Camera *cam, float fx, float fy)
{
    float sx = (2.0f * fx / (float)cam->width - 1.0f) * cam->tan_x;
    float sy = (1.0f - 2.0f * fy / (float)cam->height) * cam->tan_y;
    Ray r;
    r.o = vload3(0, cam->origin);
    r.d = normalize(vload3(0, cam->forward) + sx * vload3(0, cam->right) + sy * vload3(0, cam->up));
    r.tmin = 0.0f;
    r.tmax = INFINITY;
    return r;
}
