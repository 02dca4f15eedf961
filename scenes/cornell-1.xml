<scene version="3.0.0">
  <integrator type="direct"/>
  <sensor type="perspective">
    <float name="fov" value="39.3"/>
    <string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="0 1 3.85" target="0 1 0" up="0 1 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="64"/></sampler>
    <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/><string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.725 0.71 0.68"/></bsdf>
  <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.63 0.065 0.05"/></bsdf>
  <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.14 0.45 0.091"/></bsdf>
  <bsdf type="diffuse" id="__black"><rgb name="reflectance" value="0 0 0"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 1 0 0 0 0 1 0 1 0 0 0 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="1 0 0 0 0 0 -1 2 0 1 0 0 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="1 0 0 0 0 1 0 1 0 0 1 -1 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 0 1 -1 1 0 0 1 0 1 0 0 0 0 0 1"/></transform><ref id="red"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 0 -1 1 0 1 0 1 1 0 0 0 0 0 0 1"/></transform><ref id="green"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="-0.0927050983 0.285316955 0 0.33 0 0 1 0.6 0.285316955 0.0927050983 -0 0.35 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 -0.0927050983 0.951056516 0.615316955 0.3 0 -0 0.3 0 0.285316955 0.309016994 0.442705098 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="-0.0927050983 0 -0.951056516 0.0446830451 0 0.3 0 0.3 0.285316955 0 -0.309016994 0.257294902 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.285316955 0 -0.309016994 0.237294902 0 0.3 0 0.3 0.0927050983 0 0.951056516 0.635316955 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 0.285316955 0.309016994 0.422705098 0.3 0 0 0.3 0 0.0927050983 -0.951056516 0.0646830451 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.0877115114 0.286891427 -0 -0.35 0 0 1 1.2 0.286891427 -0.0877115114 0 -0.3 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 0.0877115114 0.956304756 -0.0631085732 0.6 0 0 0.6 0 0.286891427 -0.292371705 -0.387711511 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.0877115114 0 -0.956304756 -0.636891427 0 0.6 0 0.6 0.286891427 0 0.292371705 -0.212288489 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.286891427 0 0.292371705 -0.262288489 0 0.6 -0 0.6 -0.0877115114 0 0.956304756 -0.0131085732 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0 0.286891427 -0.292371705 -0.437711511 0.6 0 0 0.6 0 -0.0877115114 -0.956304756 -0.586891427 0 0 0 1"/></transform><ref id="white"/></shape>
  <!-- One 0.5 x 0.5 ceiling light with the total power of cornell-36's 36 lights (same RGB power). -->
  <shape type="rectangle"><transform name="to_world"><matrix value="0.25 0 0 0 0 0 -1 1.999 0 0.25 0 0 0 0 0 1"/></transform><ref id="__black"/><emitter type="area"><rgb name="radiance" value="24.0685927 21.8328721 19.9120467"/></emitter></shape>
</scene>
