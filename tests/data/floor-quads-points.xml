<scene version="3.0.0">
  <!-- Two parallelogram lights and two point lights over a diffuse floor, nothing
       else: every shading point sees every light, so the image has a closed form (Lambert's
       polygon formula, the inverse square law; tests/lights/analytic_floor.py). The lights'
       plane (y = 2.5) is above the camera (y = 2) and every camera ray points down, so no
       camera ray meets a light; coplanar lights cannot shadow one another. -->
  <integrator type="direct"/>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <string name="fov_axis" value="x"/>
    <transform name="to_world"><lookat origin="0 2 3.5" target="0 0 0" up="0 1 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="64"/></sampler>
    <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/><string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.6 0.55 0.5"/></bsdf>
  <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0 0 0"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="20"/></transform><ref id="floor"/></shape>
  <!-- A 0.5 x 0.5 square, and a 0.6 x 0.4 rectangle turned 30 degrees about y (Mitsuba's
       rectangle refuses a sheared to_world), both facing down: the matrix's third column is
       their normal. -->
  <shape type="rectangle"><transform name="to_world"><matrix value="0.25 0 0 -0.8 0 0 -1 2.5 0 0.25 0 0 0 0 0 1"/></transform><ref id="black"/><emitter type="area"><rgb name="radiance" value="8 6 4"/></emitter></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.2598076211 -0.1 0 0.85 0 0 -1 2.5 0.15 0.1732050808 0 -0.6 0 0 0 1"/></transform><ref id="black"/><emitter type="area"><rgb name="radiance" value="3 5 9"/></emitter></shape>
  <emitter type="point"><point name="position" x="0.4" y="1.0" z="0.6"/><rgb name="intensity" value="0.8 0.8 0.6"/></emitter>
  <emitter type="point"><point name="position" x="-1.2" y="0.5" z="-1.5"/><rgb name="intensity" value="0.3 0.2 0.4"/></emitter>
</scene>
