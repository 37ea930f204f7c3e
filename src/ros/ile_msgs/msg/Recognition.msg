# What ile recognised in one image.
Header header          # the image's stamp and frame
string label           # "unknown" when unknown
float32 confidence     # votes for the label among the k nearest centroids / k
float32 distance       # to the nearest centroid
bool unknown           # nothing learned yet, or the nearest centroid beyond the bundle's unknown distance
string[] top_labels    # every label among the k nearest centroids, most votes first
float32[] top_scores   # their votes / k
uint32 model_version   # the encoder's version: the bundle's model_version (0 as exported)
